"""Named hand poses (right hand, axis-angle (45,)) and a PCA pose space.

``PRESETS[name]`` is the (45,) axis-angle pose of the right hand; ``preset(name, side)`` gives the
mirror-image pose for the left hand. They are written in anatomical angles
(flexion, abduction, twist per joint, see :mod:`hoi_core.hand.limits`) and lie inside the limits.
"""
from __future__ import annotations

import numpy as np

from hoi_core.hand import limits

_J = {n: i for i, n in enumerate(("index1", "index2", "index3", "middle1", "middle2", "middle3",
                                 "pinky1", "pinky2", "pinky3", "ring1", "ring2", "ring3",
                                 "thumb1", "thumb2", "thumb3"))}


def _pose(**angles):
    """Build a pose from joint=(flex, abd, twist) keywords; the rest stay flat."""
    a = np.zeros((15, 3))
    for name, v in angles.items():
        a[_J[name]] = v
    return limits.from_anatomical(a)


def _finger(f, mcp, pip, dip, abd=0.0):
    return {f"{f}1": (mcp, abd, 0.0), f"{f}2": (pip, 0.0, 0.0), f"{f}3": (dip, 0.0, 0.0)}


_FLAT = {}
_SPREAD = dict(index1=(0.0, 0.35, 0.0), middle1=(0.0, 0.05, 0.0), ring1=(0.0, -0.25, 0.0),
               pinky1=(0.0, -0.45, 0.0), thumb1=(-0.2, 0.55, 0.0), thumb2=(-0.1, 0.0, 0.0))
_FIST = {**_finger("index", 1.35, 1.65, 0.8), **_finger("middle", 1.4, 1.7, 0.8),
         **_finger("ring", 1.4, 1.7, 0.8), **_finger("pinky", 1.4, 1.65, 0.8),
         "thumb1": (0.33, -0.24, -0.05), "thumb2": (0.74, -0.24, -0.11),
         "thumb3": (0.91, -0.10, -0.04)}
# thumb angles below were solved so that the thumb tip meets its target (see docs/hand.md)
_PINCH = {**_finger("index", 0.85, 0.95, 0.5), **_finger("middle", 0.35, 0.45, 0.2),
          **_finger("ring", 0.3, 0.4, 0.2), **_finger("pinky", 0.3, 0.4, 0.2),
          "thumb1": (0.56, -0.06, 0.14), "thumb2": (0.43, -0.15, 0.02),
          "thumb3": (0.20, -0.09, 0.01)}
_TRIPOD = {**_finger("index", 0.85, 0.9, 0.45), **_finger("middle", 0.9, 0.9, 0.45, 0.05),
           **_finger("ring", 1.1, 1.2, 0.6), **_finger("pinky", 1.1, 1.2, 0.6),
           "thumb1": (0.90, -0.35, 0.16), "thumb2": (0.0, 0.20, -0.06),
           "thumb3": (0.07, 0.10, -0.09)}
_POWER = {**_finger("index", 0.9, 1.05, 0.55), **_finger("middle", 0.95, 1.1, 0.55),
          **_finger("ring", 1.0, 1.1, 0.55), **_finger("pinky", 1.05, 1.1, 0.55),
          "thumb1": (0.88, -0.18, 0.0), "thumb2": (0.0, 0.21, -0.02),
          "thumb3": (0.07, 0.10, -0.10)}

PRESETS = {
    "flat": _pose(**_FLAT),
    "spread": _pose(**_SPREAD),
    "fist": _pose(**_FIST),
    "pinch": _pose(**_PINCH),
    "tripod": _pose(**_TRIPOD),
    "power": _pose(**_POWER),
}
for _v in PRESETS.values():
    _v.setflags(write=False)


def preset(name: str, side: str = "right") -> np.ndarray:
    """A copy of ``PRESETS[name]`` for ``side`` (mirrored for the left hand)."""
    if name not in PRESETS:
        raise KeyError(f"unknown pose {name!r}; known: {', '.join(PRESETS)}")
    p = PRESETS[name].copy()
    return limits.mirror_pose(p) if side == "left" else p


class PosePCA:
    """A linear pose space: pose = mean + coeffs @ components (manopth's ``use_pca``).

    ``components`` (n,45) has orthonormal rows; ``mean`` (45,). ``decode`` and ``encode`` take
    numpy or torch and return the same kind.
    """

    def __init__(self, mean, components, explained_variance=None):
        self.mean = np.asarray(mean, dtype=np.float64).reshape(45)
        self.components = np.asarray(components, dtype=np.float64).reshape(-1, 45)
        self.explained_variance = (None if explained_variance is None
                                   else np.asarray(explained_variance, dtype=np.float64))

    @property
    def n_components(self):
        return len(self.components)

    def _arrays_like(self, x):
        if type(x).__module__.startswith("torch"):
            import torch
            return (torch.tensor(self.mean, dtype=x.dtype, device=x.device),
                    torch.tensor(self.components, dtype=x.dtype, device=x.device))
        return self.mean, self.components

    def decode(self, coeffs):
        """(...,n) coefficients -> (...,45) axis-angle pose."""
        m, C = self._arrays_like(coeffs)
        return m + coeffs @ C

    def encode(self, poses):
        """(...,45) poses -> (...,n) coefficients (orthogonal projection)."""
        m, C = self._arrays_like(poses)
        return (poses - m) @ C.T

    def save(self, path):
        np.savez(path, mean=self.mean, components=self.components,
                 explained_variance=(self.explained_variance if self.explained_variance is not None
                                     else np.zeros(0)))

    @classmethod
    def load(cls, path):
        with np.load(path, allow_pickle=False) as z:
            ev = z["explained_variance"]
            return cls(z["mean"], z["components"], ev if ev.size else None)


def fit_pca(poses, n: int) -> PosePCA:
    """PCA of (N,45) poses (e.g. the project's own synthesised grasps) with ``n`` components."""
    X = np.asarray(poses, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 45:
        raise ValueError(f"poses must have shape (N,45), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("poses contain NaN or inf")
    if not (1 <= n <= min(45, len(X))):
        raise ValueError(f"n must be in [1, {min(45, len(X))}], got {n}")
    mean = X.mean(0)
    _u, s, vt = np.linalg.svd(X - mean, full_matrices=False)
    var = s ** 2 / max(len(X) - 1, 1)
    return PosePCA(mean, vt[:n], var[:n])
