"""Seeded area-weighted surface sampling (the GF protocol's ``sample_surface``, made reproducible)."""
from __future__ import annotations

import numpy as np


def as_generator(seed) -> np.random.Generator:
    """An int seed, ``None`` (→ seed 0, never the global state) or a Generator → Generator."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(0 if seed is None else int(seed))


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def sample_surface(vertices, faces, n: int, seed=0, return_faces: bool = False):
    """``n`` points uniformly distributed over the surface area (faces picked ∝ area, then uniform
    barycentric coordinates). Deterministic for a given seed. Returns (n, 3) float64 (and face ids).

    Raises ValueError when the mesh has no area (callers turn that into a reported failure).
    """
    rng = as_generator(seed)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise ValueError("mesh has no faces")
    area = face_areas(v, f)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("mesh has zero or non-finite surface area")
    cdf = np.cumsum(area) / total
    fid = np.searchsorted(cdf, rng.random(n), side="right")
    fid = np.minimum(fid, len(f) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    a, b, c = v[f[fid, 0]], v[f[fid, 1]], v[f[fid, 2]]
    pts = a + (b - a) * r1[:, None] + (c - a) * r2[:, None]
    return (pts, fid) if return_faces else pts
