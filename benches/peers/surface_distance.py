"""SciPy and trimesh computing what `geometry::surface_distance` computes, on the same points.

Usage: surface_distance.py DIR THRESHOLD... DIR holds result.f32 and reference.f32 (n x 3
points), result_normals.f32 and reference_normals.f32 (n x 3), emd_a.f32 and emd_b.f32
(k x 3 each), and mesh_vertices.f32 / mesh_faces.u32 (the result mesh). Prints one JSON line:
Chamfer distance (mean squared nearest distance both ways, summed), accuracy (the distance
within which 90% of result points lie of the reference), precision / recall / F-score per
threshold, normal consistency (mean absolute cosine with the nearest neighbour's normal, both
ways, averaged), EMD (mean matched distance under SciPy's linear_sum_assignment), and the mesh's
pieces (connected by shared vertices) and closedness (every edge shared by two faces, windings
consistent) by trimesh, and the seconds of the distance computations.
"""
import json
import math
import sys
import time

import numpy as np
import trimesh
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

d = sys.argv[1]
thresholds = [float(t) for t in sys.argv[2:]]


def load(name, dtype=np.float32):
    return np.fromfile(f"{d}/{name}", dtype=dtype).reshape(-1, 3)


a = load("result.f32").astype(np.float64)
b = load("reference.f32").astype(np.float64)
an = load("result_normals.f32").astype(np.float64)
bn = load("reference_normals.f32").astype(np.float64)
start = time.perf_counter()
da, ia = cKDTree(b).query(a)
db, ib = cKDTree(a).query(b)
chamfer = float(np.mean(da**2) + np.mean(db**2))
ordered = np.sort(da)
accuracy = float(ordered[max(math.ceil(0.9 * len(ordered)) - 1, 0)])
f_scores = []
for t in thresholds:
    p = float(np.mean(da <= t))
    r = float(np.mean(db <= t))
    f_scores.append([t, p, r, 2 * p * r / (p + r) if p + r > 0 else 0.0])
nc = 0.5 * (
    float(np.mean(np.abs(np.sum(an * bn[ia], axis=1))))
    + float(np.mean(np.abs(np.sum(bn * an[ib], axis=1))))
)
ea = load("emd_a.f32").astype(np.float64)
eb = load("emd_b.f32").astype(np.float64)
cost = cdist(ea, eb)
rows, cols = linear_sum_assignment(cost)
emd = float(cost[rows, cols].mean())
seconds = time.perf_counter() - start
mesh = trimesh.Trimesh(
    vertices=load("mesh_vertices.f32"), faces=load("mesh_faces.u32", np.uint32), process=False
)
pieces = len(trimesh.graph.connected_components(mesh.edges_unique, min_len=1))
closed = bool(mesh.is_watertight and mesh.is_winding_consistent)
print(
    json.dumps(
        {
            "chamfer": chamfer,
            "accuracy": accuracy,
            "f_scores": f_scores,
            "normal_consistency": nc,
            "emd": emd,
            "pieces": pieces,
            "closed": closed,
            "seconds": seconds,
        }
    )
)
