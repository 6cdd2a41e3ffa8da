"""Small triangle-mesh helpers shared by grasp synthesis and texture baking (numpy only)."""
from __future__ import annotations

import numpy as np


def vertex_normals(v, f) -> np.ndarray:
    """(N,3) unit vertex normals: the area-weighted sum of the adjacent faces' normals
    (counter-clockwise faces point outwards); a vertex without faces gets a zero vector. Computed in
    the vertices' own float type (grasp synthesis passes float32 and its results depend on it)."""
    v = np.asarray(v)
    if not np.issubdtype(v.dtype, np.floating):
        v = v.astype(np.float64)
    f = np.asarray(f, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)
