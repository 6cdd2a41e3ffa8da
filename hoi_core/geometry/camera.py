"""OpenCV pinhole camera helpers (pure numpy).

Convention (whole project): camera x right, y down, z forward; ``K = [[fx,0,cx],[0,fy,cy],[0,0,1]]``
in pixels; extrinsics ``cTw`` (world → camera). Pixel (u, v) covers [u, u+1) × [v, v+1), so its
centre is (u + 0.5, v + 0.5): a point on the optical axis projects to (cx, cy), and an image of
width W with the principal point in the middle has cx = W / 2.
"""
from __future__ import annotations

import numpy as np


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def intrinsics_from_fov(width: int, height: int, fov_x_deg: float) -> np.ndarray:
    """K for a horizontal field of view, square pixels, principal point at the image centre."""
    fx = 0.5 * width / np.tan(0.5 * np.radians(fov_x_deg))
    return intrinsics(fx, fx, width / 2.0, height / 2.0)


def check_K(K, name: str = "K") -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"{name} must be a finite 3x3 matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 \
            or K[2, 2] != 1:
        raise ValueError(f"{name} must be [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, got {K.tolist()}")
    return K


def fov(K, width: int, height: int) -> tuple[float, float]:
    """(horizontal, vertical) field of view in degrees (principal point at the centre assumed)."""
    K = np.asarray(K, dtype=np.float64)
    return (float(np.degrees(2 * np.arctan(0.5 * width / K[0, 0]))),
            float(np.degrees(2 * np.arctan(0.5 * height / K[1, 1]))))


def scale_K(K, sx: float, sy: float | None = None) -> np.ndarray:
    """K after resizing the image by (sx, sy) (pixel edges scale, so cx scales as well)."""
    sy = sx if sy is None else sy
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, :] *= sx
    K[1, :] *= sy
    K[2] = [0, 0, 1]
    return K


def crop_K(K, x0: float, y0: float) -> np.ndarray:
    """K after cropping the image so that pixel (x0, y0) becomes (0, 0)."""
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def to_camera(cTw, points_w) -> np.ndarray:
    T = np.asarray(cTw, dtype=np.float64)
    return np.asarray(points_w, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def project(K, points_c, return_depth: bool = False):
    """Camera-frame points (…,3) → pixel coordinates (…,2) (continuous; centre of pixel u is u+0.5).

    Points with z <= 0 give NaN pixels.
    """
    K = np.asarray(K, dtype=np.float64)
    p = np.asarray(points_c, dtype=np.float64)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * p[..., 0] / z + K[0, 2]
        v = K[1, 1] * p[..., 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=-1)
    uv[z <= 0] = np.nan
    return (uv, z) if return_depth else uv


def project_world(K, cTw, points_w, return_depth: bool = False):
    return project(K, to_camera(cTw, points_w), return_depth=return_depth)


def backproject(K, uv, depth) -> np.ndarray:
    """Pixel coordinates (…,2) and planar depth z (…,) → camera-frame points (…,3)."""
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    x = (uv[..., 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[..., 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1)


def pixel_centers(width: int, height: int) -> np.ndarray:
    """(H, W, 2) array of pixel-centre coordinates (u + 0.5, v + 0.5)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([u, v], axis=-1)


def depth_to_points(K, depth, cTw=None, mask=None) -> np.ndarray:
    """Planar depth image (H, W) → (N, 3) points (camera frame, or world frame when cTw is given)
    for pixels with finite positive depth (and ``mask``)."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0) & (d < 1e9)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    uv = pixel_centers(d.shape[1], d.shape[0])[ok]
    p = backproject(K, uv, d[ok])
    if cTw is not None:
        T = np.linalg.inv(np.asarray(cTw, dtype=np.float64))
        p = p @ T[:3, :3].T + T[:3, 3]
    return p
