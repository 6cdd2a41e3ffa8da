"""4×4 homogeneous transforms named ``aTb`` (maps points in frame b to frame a). Pure numpy.

The one numpy home of the small rotation and camera helpers (field report D3–D5): Rodrigues
(:func:`rodrigues`, batched and smooth at zero; :func:`axis_angle_to_matrix`, one vector),
:func:`inverse`, :func:`look_at_cTw` (the OpenCV camera convention of
``hoi_core.scene.spec``) and the rigid-matrix check (:func:`is_rigid`, one :data:`RIGID_TOL`).
``hoi_core.scene.spec`` keeps standard-library twins of ``look_at_cTw`` and the rigid check (it must
stay stdlib); tests/geometry/test_transforms_twins.py holds them equal. The torch Rodrigues lives in
``hoi_core.hand.model``. Light (numpy only): vendored into the Blender extension.
"""
from __future__ import annotations

import math

import numpy as np

#: The one tolerance of "is this matrix rigid": the largest deviation allowed of each entry of
#: RᵀR from I and of the last row from (0, 0, 0, 1). ``hoi_core.scene.spec.RIGID_TOL`` is the same.
RIGID_TOL = 1e-4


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


def rodrigues(r) -> np.ndarray:
    """Axis-angle (...,3) → rotation matrices (...,3,3); smooth at zero (the numpy twin of
    ``hoi_core.hand.model.rodrigues``: θ = sqrt(|r|² + 1e-16), no branch)."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.sqrt((r * r).sum(-1, keepdims=True) + 1e-16)
    k = r / theta
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    z = np.zeros_like(kx)
    K = np.stack([z, -kz, ky, kz, z, -kx, -ky, kx, z], -1).reshape(r.shape[:-1] + (3, 3))
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def random_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    """A random 3×3 rotation near I: :func:`rodrigues` of an axis-angle drawn from
    ``rng.normal(size=(1, 3)) * sigma_rad`` (the iHOI trainer's wrist jitter and its evaluation's)."""
    return np.asarray(rodrigues(rng.normal(size=(1, 3)) * sigma_rad)).reshape(3, 3)


def uniform_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3×3 rotation: the matrix of a unit quaternion ``rng.normal(size=4)`` normalised
    (w, x, y, z) — four normal draws, the sdf bank's and the synthetic views' rotations."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def axis_angle_to_matrix(aa) -> np.ndarray:
    """One axis-angle (3,) → rotation 3×3, exactly I below 1e-12 rad (scalar ``math`` sine and
    cosine: the scene sampler's rotations, bit for bit). Batches: :func:`rodrigues`."""
    aa = np.asarray(aa, dtype=np.float64).reshape(3)
    th = float(np.linalg.norm(aa))
    if th < 1e-12:
        return np.eye(3)
    k = aa / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def is_rigid(T, tol: float = RIGID_TOL) -> bool:
    """Whether ``T`` is a finite 4×4 rigid transform (or a 3×3 rotation): every entry of RᵀR within
    ``tol`` of I, the last row of a 4×4 within ``tol`` of (0, 0, 0, 1), det R > 0 (no reflection,
    no scale)."""
    m = np.asarray(T, dtype=np.float64)
    if m.shape not in ((4, 4), (3, 3)) or not np.all(np.isfinite(m)):
        return False
    R = m[:3, :3]
    if m.shape == (4, 4) and np.max(np.abs(m[3] - (0.0, 0.0, 0.0, 1.0))) > tol:
        return False
    return bool(np.max(np.abs(R.T @ R - np.eye(3))) <= tol and np.linalg.det(R) > 0)


def _unit3(a: np.ndarray) -> np.ndarray:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if n < 1e-12:
        raise ValueError("zero-length vector")
    return a / n


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def look_at_cTw(eye, target, up=(0.0, 0.0, 1.0), roll_deg: float = 0.0) -> np.ndarray:
    """OpenCV world→camera transform (4×4) of a camera at ``eye`` looking at ``target`` (z forward,
    y down, x right; ``up`` is the world direction that appears up in the image), then rolled by
    ``roll_deg`` about its optical axis. Equal to the last bit to ``hoi_core.scene.spec.look_at_cTw``
    (the same operations in the same order) and to ``hoi_core.scene.sample.look_at_cTw`` with a roll."""
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    z = _unit3(np.asarray(target, dtype=np.float64).reshape(3) - eye)
    x = _cross3(z, np.asarray(up, dtype=np.float64).reshape(3))
    if math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) < 1e-9:  # looking along up
        x = _cross3(z, np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0]))
    x = _unit3(x)
    y = _cross3(z, x)
    cTw = np.eye(4)
    cTw[0, :3], cTw[1, :3], cTw[2, :3] = x, y, z  # rows: camera axes in world coordinates
    for i in range(3):
        cTw[i, 3] = -(cTw[i, 0] * eye[0] + cTw[i, 1] * eye[1] + cTw[i, 2] * eye[2])
    if roll_deg:
        a = math.radians(roll_deg)
        c, s = math.cos(a), math.sin(a)
        cTw = make(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])) @ cTw
    return cTw
