"""Exact object SDF samples of one mesh, in its own frame (iHOI's training targets):
:func:`sample_mesh` — most samples near the surface (DeepSDF sampling), some uniform in the hand-frame
grid cube; exact distances (:func:`hoi_core.geometry.sdf.points_sdf`).

The dataset job that writes them per frame (``hoi dataset sdf-samples``: ``sdf_samples_<n>.npz``,
its file format, seeds and reader) is :mod:`hoi_core.data.sdf_samples`; its names are re-exported
here for old imports.
"""
from __future__ import annotations

import numpy as np

from hoi_core.errors import InputError

DEFAULT_N = 20_000
DEFAULT_NEAR = 0.95
DEFAULT_BAND = 0.02

# moved to hoi_core.data.sdf_samples (a dataset job); resolved lazily (data imports this module)
_MOVED = ("SAMPLES_VERSION", "TEMP_PREFIX", "samples_filename", "frame_seed", "object_mesh_h",
          "write_frame_samples", "load_frame_samples", "process_dataset")


def __getattr__(name):
    if name in _MOVED:
        from hoi_core.data import sdf_samples as _data

        return getattr(_data, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def sample_mesh(vertices, faces, n: int = DEFAULT_N, near_frac: float = DEFAULT_NEAR,
                band: float = DEFAULT_BAND, seed: int = 0) -> dict:
    """{"points" (n,3) float32, "sdf" (n,) float32, "n_near"} for one mesh (see the module doc)."""
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.sampling import sample_surface
    from hoi_core.geometry.sdf import points_sdf

    if n < 1:
        raise InputError(f"--n {n}: must be at least 1")
    if not 0.0 <= near_frac <= 1.0:
        raise InputError(f"near_frac {near_frac}: must be in [0, 1]")
    rng = np.random.default_rng(seed)
    n_near = int(round(n * near_frac))
    g = hand_grid(16)
    surf = sample_surface(vertices, faces, n_near, seed=rng) if n_near else np.zeros((0, 3))
    sigma = np.where(np.arange(n_near) % 2 == 0, 0.003, 0.01)[:, None]
    off = rng.normal(size=(n_near, 3)) * sigma
    length = np.linalg.norm(off, axis=1, keepdims=True)
    off = off * np.minimum(1.0, band / np.maximum(length, 1e-12))
    near = surf + off
    uni = np.asarray(g.center) + (rng.random((n - n_near, 3)) - 0.5) * g.side
    pts = np.concatenate([near, uni])
    sdf = points_sdf(vertices, faces, pts)
    return {"points": pts.astype(np.float32), "sdf": sdf.astype(np.float32), "n_near": n_near}
