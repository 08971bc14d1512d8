"""scikit-image's marching cubes on the grid written by `spaghetti bench mcubes` or the peer test.

Usage: mcubes.py GRID.f32 NX NY NZ SPACING LEVEL REPEATS. The grid is x-fastest (our layout);
prints one JSON line: best wall time, vertex and face counts and surface area.
"""
import json
import sys
import time

import numpy as np
from skimage import measure

path = sys.argv[1]
nx, ny, nz = (int(v) for v in sys.argv[2:5])
spacing, level, repeats = float(sys.argv[5]), float(sys.argv[6]), int(sys.argv[7])
vol = np.fromfile(path, dtype=np.float32).reshape(nz, ny, nx)
best = float("inf")
for _ in range(repeats):
    t = time.perf_counter()
    verts, faces, _normals, _values = measure.marching_cubes(vol, level, spacing=(spacing,) * 3)
    best = min(best, time.perf_counter() - t)
area = measure.mesh_surface_area(verts, faces)
print(json.dumps({"seconds": best, "vertices": int(len(verts)), "faces": int(len(faces)), "area": float(area)}))
