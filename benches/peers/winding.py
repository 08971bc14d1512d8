"""libigl's fast winding number on the mesh and queries written by `spaghetti bench winding`.

Usage: winding.py DIR REPEATS. DIR holds vertices.f32 (n x 3), faces.u32 (m x 3) and
queries.f32 (q x 3); writes igl_values.f64 and prints one JSON line with the best wall time of
REPEATS calls (each call builds libigl's tree and answers every query, as ours does).
"""
import json
import sys
import time

import numpy as np
import igl

d, repeats = sys.argv[1], int(sys.argv[2])
V = np.fromfile(f"{d}/vertices.f32", dtype=np.float32).reshape(-1, 3).astype(np.float64)
F = np.fromfile(f"{d}/faces.u32", dtype=np.uint32).reshape(-1, 3).astype(np.int64)
Q = np.fromfile(f"{d}/queries.f32", dtype=np.float32).reshape(-1, 3).astype(np.float64)
best = float("inf")
for _ in range(repeats):
    t = time.perf_counter()
    W = igl.fast_winding_number(V, F, Q)
    best = min(best, time.perf_counter() - t)
np.asarray(W, dtype=np.float64).tofile(f"{d}/igl_values.f64")
print(json.dumps({"seconds": best, "faces": int(F.shape[0]), "queries": int(Q.shape[0])}))
