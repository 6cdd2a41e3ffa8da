"""4×4 homogeneous transforms named ``aTb`` (maps points in frame b to frame a). Pure numpy."""
from __future__ import annotations

import numpy as np


def as_matrix(T, name: str = "transform") -> np.ndarray:
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 4x4 matrix, got shape {m.shape}")
    return m


def make(R=None, t=None, s: float = 1.0) -> np.ndarray:
    """4×4 from rotation R (3×3), translation t (3,) and uniform scale s: x ↦ s·R·x + t."""
    m = np.eye(4)
    m[:3, :3] = s * (np.eye(3) if R is None else np.asarray(R, dtype=np.float64))
    if t is not None:
        m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m


def apply(aTb, points) -> np.ndarray:
    """Map points (…,3) from frame b to frame a."""
    T = np.asarray(aTb, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def apply_dir(aTb, dirs) -> np.ndarray:
    """Map directions (…,3) (no translation)."""
    T = np.asarray(aTb, dtype=np.float64)
    return np.asarray(dirs, dtype=np.float64) @ T[:3, :3].T


def inverse(aTb) -> np.ndarray:
    """bTa. Exact for rigid and similarity transforms, general inverse otherwise."""
    T = np.asarray(aTb, dtype=np.float64)
    A = T[:3, :3]
    s2 = np.mean(np.sum(A * A, axis=0))
    if s2 > 0 and np.allclose(A.T @ A, s2 * np.eye(3), atol=1e-9 * max(1.0, s2)):
        Ai = A.T / s2
        out = np.eye(4)
        out[:3, :3] = Ai
        out[:3, 3] = -Ai @ T[:3, 3]
        return out
    return np.linalg.inv(T)


def compose(*Ts) -> np.ndarray:
    """compose(aTb, bTc, cTd) = aTd (reads right to left, like ``aTb @ bTc @ cTd``)."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def axis_angle_to_matrix(aa) -> np.ndarray:
    """Rodrigues: axis-angle (3,) → rotation 3×3."""
    aa = np.asarray(aa, dtype=np.float64).reshape(3)
    th = np.linalg.norm(aa)
    if th < 1e-12:
        return np.eye(3)
    k = aa / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def is_rigid(T, atol: float = 1e-6) -> bool:
    R = np.asarray(T, dtype=np.float64)[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=atol) and np.linalg.det(R) > 0)
