"""Seeded camera rigs (:func:`sample_rig`: ``dexycb`` rings around the wrist, ``obman`` close-up
views) and the small numpy geometry the scene samplers share (rotations, rigid transforms, look-at,
light poses). World frame ``w``: metres, +z up; cameras follow the OpenCV convention (``cTw``)."""
from __future__ import annotations

import math

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.geometry.transforms import axis_angle_to_matrix
from hoi_core.scene import spec as S

RIGS = ("dexycb", "obman")

# --------------------------------------------------------------------------------------------
# small numpy geometry


#: axis-angle (3,) → rotation 3×3: the toolkit's one Rodrigues (the same operations as the copy it replaces)
_rotvec_to_matrix = axis_angle_to_matrix


def _matrix_to_rotvec(R) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_rotvec()


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _apply(T, pts) -> np.ndarray:
    T = np.asarray(T, np.float64)
    return np.asarray(pts, np.float64) @ T[:3, :3].T + T[:3, 3]


def _inv(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    return _rigid(R.T, -R.T @ t)


def look_at_cTw(eye, target, roll_deg: float = 0.0) -> np.ndarray:
    """OpenCV ``cTw`` of a camera at ``eye`` looking at ``target`` with world +z up in the image,
    then rolled by ``roll_deg`` about its optical axis."""
    cTw = np.asarray(S.look_at_cTw([float(x) for x in eye], [float(x) for x in target]), np.float64)
    if roll_deg:
        cTw = _rigid(_rot_z(math.radians(roll_deg)), np.zeros(3)) @ cTw
    return cTw


def light_wTl(position, target) -> np.ndarray:
    """Pose of a light at ``position`` whose −z axis points at ``target`` (Blender lights)."""
    p, t = np.asarray(position, np.float64), np.asarray(target, np.float64)
    z = p - t
    z /= np.linalg.norm(z)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return _rigid(np.stack([x, y, z], 1), p)


# --------------------------------------------------------------------------------------------
# camera rigs


def sample_rig(rng: np.random.Generator, wrist, hand_center=None, kind: str = "dexycb",
               n_views: int = 8, width: int = 256, height: int = 256,
               distance=(0.5, 1.2), hfov_deg=(40.0, 70.0), table_z: float | None = 0.0,
               min_height_above_table: float = 0.15) -> list[dict]:
    """Sample a camera rig (list of SceneSpec camera dicts).

    ``dexycb``: ``n_views`` cameras spread in azimuth around the hand (even spacing with jitter),
    ``distance`` metres from the wrist, elevation mostly in the upper hemisphere (a few slightly
    below the wrist but never below ``table_z + min_height_above_table``), each looking at a point
    of the wrist region (the wrist moved up to 35% toward the hand centre, plus ±1.5 cm jitter), a
    few degrees of roll, horizontal FOV drawn from ``hfov_deg``, principal point near the centre.

    ``obman``: ``n_views`` (usually 1) cameras close to the hand (default 0.35–0.6 m when
    ``distance`` is left at the DexYCB default), looking at the hand centre from a random
    direction of the upper hemisphere.
    """
    if kind not in RIGS:
        raise InputError(f"rig: unknown kind {kind!r}; one of {', '.join(RIGS)}")
    if n_views < 1:
        raise InputError(f"rig: views must be >= 1, got {n_views}")
    wrist = np.asarray(wrist, np.float64)
    hc = wrist if hand_center is None else np.asarray(hand_center, np.float64)
    d_lo, d_hi = (float(distance[0]), float(distance[1]))
    f_lo, f_hi = (float(hfov_deg[0]), float(hfov_deg[1]))
    if kind == "obman" and (d_lo, d_hi) == (0.5, 1.2):
        d_lo, d_hi = 0.35, 0.6
    cams = []
    base = rng.uniform(0.0, 2 * math.pi)
    for i in range(n_views):
        d = rng.uniform(d_lo, d_hi)
        if kind == "dexycb":
            az = base + 2 * math.pi * (i + rng.uniform(-0.3, 0.3)) / n_views
            el = math.radians(rng.uniform(-8.0, 5.0) if rng.random() < 0.15 else rng.uniform(8.0, 70.0))
            centre = wrist
        else:
            az = rng.uniform(0.0, 2 * math.pi)
            el = math.radians(rng.uniform(0.0, 80.0))
            centre = hc
        if table_z is not None:  # never below the table: raise the elevation if needed
            s_min = (table_z + min_height_above_table - centre[2]) / d
            if s_min > 0.999:
                raise HoiError(f"rig: the hand is {centre[2] - table_z:.2f} m above the table; "
                               f"a camera at {d:.2f} m cannot clear it")
            el = max(el, math.asin(max(-1.0, s_min)) + 1e-3)
        direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        eye = centre + d * direction
        if kind == "dexycb":
            target = wrist + rng.uniform(0.0, 0.35) * (hc - wrist) + rng.uniform(-0.015, 0.015, 3)
            roll = rng.uniform(-6.0, 6.0)
        else:
            target = hc + rng.uniform(-0.01, 0.01, 3)
            roll = rng.uniform(-10.0, 10.0)
        hfov = rng.uniform(f_lo, f_hi)
        K = np.asarray(S.intrinsics(width, height, hfov))
        K[0, 2] += rng.normal(0.0, 0.005 * width)
        K[1, 2] += rng.normal(0.0, 0.005 * height)
        cams.append({"name": f"cam{i:02d}", "width": int(width), "height": int(height),
                     "K": K.tolist(), "cTw": look_at_cTw(eye, target, roll).tolist()})
    return cams


# --------------------------------------------------------------------------------------------
# materials, lights, world
