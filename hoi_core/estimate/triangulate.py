"""Multi-view triangulation of 2D keypoints: confidence-weighted DLT with outlier rejection (numpy).

    tri = triangulate(uv, conf, Ks, cTws)      # uv (V,J,2) px, conf (V,J), Ks (V,3,3), cTws (V,4,4)
    tri.points (J,3) world metres (NaN where invalid), tri.valid (J,), tri.used (V,J), tri.reproj_px (V,J)

Conventions: OpenCV cameras (x right, y down, z forward), ``cTws[v]`` maps world points to camera
``v``; pixel coordinates are continuous with the centre of pixel column u at u + 0.5 (as
:mod:`hoi_core.geometry.camera`); metres.

Method, per joint (vectorised over joints and view pairs):

1. Observations: views with ``conf >= min_conf`` and finite ``uv``; the rest are ignored.
2. Robust start (>= 3 observations): the two-view DLT of every pair of observing views (exhaustive
   RANSAC over pairs; V <= ~16 gives <= 120 pairs), scored by the confidence sum of the views that
   reproject within ``thresh_px`` (the pair's point must lie in front of both cameras); the best
   pair's inliers are the consensus set.
3. Refit: the DLT on the consensus set. Each view contributes the rows ``x P3 - P1`` and
   ``y P3 - P2`` in normalised camera coordinates ``(x, y, 1) = K^-1 (u, v, 1)`` (``P = cTw[:3]``),
   scaled by ``conf``; a second solve rescales each view's rows by ``f / z`` (its focal length over
   the point's depth in it), which turns the algebraic residual into a pixel residual.
4. Iterative rejection: while the worst kept view reprojects farther than ``thresh_px`` (or sees
   the point behind it) and more than ``min_views`` views remain, drop that view and re-solve.
5. Final estimate: the homogeneous DLT of the kept views by SVD (the same two weightings). The
   pair hypotheses and the intermediate refits solve the inhomogeneous DLT (X = (x, y, z, 1)) by
   its 3x3 normal equations in closed form, vectorised: batched LAPACK calls on hundreds of tiny
   matrices cost ~10x more than the arithmetic (and threaded BLAS stalls on a shared machine).
6. A joint is valid when >= ``min_views`` views remain and the point is in front of all of them.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from hoi_core.errors import InputError


@dataclass
class Triangulation:
    """Result of :func:`triangulate` for J joints seen by V views."""

    points: np.ndarray      # (J,3) world metres, NaN where not valid
    valid: np.ndarray       # (J,) bool
    used: np.ndarray        # (V,J) bool: the views kept for each joint's final estimate
    reproj_px: np.ndarray   # (V,J) reprojection error of the final point in every view (NaN: behind / invalid)
    n_used: np.ndarray      # (J,) int: used.sum(0)


def _check(uv, conf, Ks, cTws):
    uv = np.asarray(uv, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    Ks = np.asarray(Ks, dtype=np.float64)
    cTws = np.asarray(cTws, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[-1] != 2:
        raise InputError(f"uv must have shape (V,J,2), got {uv.shape}")
    V, J = uv.shape[:2]
    if V == 0:
        raise InputError("triangulate needs at least one view (got 0)")
    if conf.shape != (V, J):
        raise InputError(f"conf must have shape (V,J) = ({V},{J}), got {conf.shape}")
    if Ks.shape != (V, 3, 3):
        raise InputError(f"Ks must have shape (V,3,3) = ({V},3,3), got {Ks.shape}")
    if cTws.shape != (V, 4, 4):
        raise InputError(f"cTws must have shape (V,4,4) = ({V},4,4), got {cTws.shape}")
    for name, a in (("Ks", Ks), ("cTws", cTws)):
        bad = ~np.all(np.isfinite(a.reshape(V, -1)), axis=1)
        if bad.any():
            raise InputError(f"{name} of view(s) {np.nonzero(bad)[0].tolist()} contain NaN or inf")
    if np.any(Ks[:, 0, 0] <= 0) or np.any(Ks[:, 1, 1] <= 0) or np.any(Ks[:, 2] != [0.0, 0.0, 1.0]):
        raise InputError("Ks must be intrinsic matrices [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
    cf = conf[np.isfinite(conf)]
    if cf.size and (cf.min() < 0 or cf.max() > 1):
        raise InputError(f"conf must lie in [0, 1], got values in [{cf.min():g}, {cf.max():g}]")
    return uv, conf, Ks, cTws


def _project(points, Ks, cTws):
    """World points (...,J,3) -> pixels (...,V,J,2) and camera depth (...,V,J).

    Elementwise numpy (no BLAS/LAPACK calls: batched tiny matrix calls cost far more than the
    arithmetic, and threaded BLAS on a shared machine costs milliseconds per call).
    """
    R, t = cTws[:, :3, :3], cTws[:, :3, 3]
    X = points[..., None, :, None, :]                              # (...,1,J,1,3)
    Xc = (X * R[:, None]).sum(-1) + t[:, None]                     # (...,V,J,3)
    z = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = Xc[..., 0] / z, Xc[..., 1] / z
    K = Ks[:, None]
    u = K[..., 0, 0] * x + K[..., 0, 1] * y + K[..., 0, 2]
    v = K[..., 1, 1] * y + K[..., 1, 2]
    return np.stack([u, v], -1), z


def reprojection_errors(points, uv, Ks, cTws) -> np.ndarray:
    """(V,J) pixel distance between the projection of ``points`` (J,3) (world) and ``uv`` (V,J,2).

    NaN where the point is behind the camera (z <= 0) or not finite.
    """
    points = np.asarray(points, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    Ks = np.asarray(Ks, dtype=np.float64)
    cTws = np.asarray(cTws, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points must have shape (J,3), got {points.shape}")
    if Ks.ndim != 3 or uv.shape != (len(Ks), len(points), 2) or cTws.shape != (len(Ks), 4, 4):
        raise InputError(f"uv (V,J,2), Ks (V,3,3), cTws (V,4,4) expected; got {uv.shape}, "
                         f"{Ks.shape}, {cTws.shape} for {len(points)} points")
    uvp, z = _project(points, Ks, cTws)
    err = np.linalg.norm(uvp - uv, axis=-1)
    return np.where(z > 0, err, np.nan)


def _rows(uv, Ks, cTws):
    """(V,J,2,4) DLT rows in normalised camera coordinates (x, y, 1) = K^-1 (u, v, 1)."""
    K = Ks[:, None]
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    x = (uv[..., 0] - K[..., 0, 2] - K[..., 0, 1] * y) / K[..., 0, 0]
    P = cTws[:, None, :3, :]                                        # (V,1,3,4)
    r1 = x[..., None] * P[..., 2, :] - P[..., 0, :]
    r2 = y[..., None] * P[..., 2, :] - P[..., 1, :]
    return np.stack([r1, r2], 2)


def _normal(A):
    """Per-view normal matrices (V,J,4,4) = sum over a view's two DLT rows of a a^T."""
    return (A[..., :, None] * A[..., None, :]).sum(-3)


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def _solve_normal(N4):
    """Inhomogeneous DLT (X = (x, y, z, 1)) from summed normal matrices (...,4,4): the 3x3 normal
    equations solved in closed form (adjugate), vectorised; NaN where singular."""
    M = N4[..., :3, :3]
    b = -N4[..., :3, 3]
    c0, c1, c2 = _cross(M[..., 1, :], M[..., 2, :]), _cross(M[..., 2, :], M[..., 0, :]), \
        _cross(M[..., 0, :], M[..., 1, :])
    det = (M[..., 0, :] * c0).sum(-1)
    scale = np.abs(M).max(axis=(-1, -2)) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        X = np.stack([(c0 * b).sum(-1), (c1 * b).sum(-1), (c2 * b).sum(-1)], -1) / det[..., None]
    X[~(np.abs(det) > 1e-14 * scale)] = np.nan
    return X


def _solve_ls(N, w):
    """Weighted inhomogeneous DLT: per-view normal matrices N (V,J,4,4), weights w (V,J) -> (J,3)."""
    return _solve_normal(((w * w)[..., None, None] * N).sum(0))


def _solve_svd(A, w):
    """Weighted homogeneous DLT by SVD: A (V,J,2,4), w (V,J) -> (J,3) (NaN at infinity)."""
    M = (A * w[..., None, None]).transpose(1, 0, 2, 3).reshape(A.shape[1], -1, 4)
    _u, _s, vh = np.linalg.svd(M, full_matrices=False)
    Xh = vh[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[..., :3] / Xh[..., 3:]
    X[np.abs(Xh[..., 3]) < 1e-12] = np.nan
    return X


def _depth_weights(X, conf, used, Ks, cTws):
    """conf * used * f / z: rescales each view's rows so the algebraic residual is in pixels."""
    _uvp, z = _project(np.nan_to_num(X), Ks, cTws)
    f = 0.5 * (Ks[:, 0, 0] + Ks[:, 1, 1])
    s = f[:, None] / np.maximum(np.abs(z), 1e-6)
    s = s / np.maximum(s.max(0, keepdims=True), 1e-300)           # relative (conditioning)
    return conf * used * s


def _refit(A, N, conf, used, Ks, cTws, svd=False):
    """DLT on the used views, then once more with the rows rescaled by f / z (SVD if ``svd``)."""
    X = _solve_ls(N, conf * used)
    w2 = _depth_weights(X, conf, used, Ks, cTws)
    X2 = _solve_svd(A, w2) if svd else _solve_ls(N, w2)
    bad = ~np.all(np.isfinite(X2), axis=1)
    X2[bad] = X[bad]
    return X2


def triangulate(uv, conf, Ks, cTws, min_views: int = 2, thresh_px: float = 6.0,
                min_conf: float = 0.05, noise_scale: float | None = None) -> Triangulation:
    """Triangulate J keypoints seen by V calibrated views (see the module docstring).

    uv (V,J,2) pixels (continuous, OpenCV); conf (V,J) in [0,1] (0: not detected; below
    ``min_conf`` or NaN uv: ignored); Ks (V,3,3); cTws (V,4,4) world -> camera. ``thresh_px``:
    inlier threshold of the pair consensus and of the rejection loop. ``noise_scale``: when given,
    the threshold adapts to the keypoints' own noise — ``max(thresh_px, noise_scale × m)`` with m the
    median reprojection error of the all-view DLTs over every observation (a robust noise level:
    1–2 px keypoints keep ``thresh_px``; 15 px keypoints would otherwise drop views until two are
    left). Fully vectorised: 8 views x 21 joints take ~1-2 ms.
    """
    uv, conf, Ks, cTws = _check(uv, conf, Ks, cTws)
    if int(min_views) < 2:
        raise InputError(f"min_views must be at least 2, got {min_views}")
    if noise_scale is not None and not (np.isfinite(noise_scale) and noise_scale > 0):
        raise InputError(f"noise_scale must be a positive number, got {noise_scale!r}")
    min_views = int(min_views)
    V, J = uv.shape[:2]
    obs = (np.nan_to_num(conf, nan=0.0) >= min_conf) & (conf > 0) & np.all(np.isfinite(uv), -1)
    conf = np.where(obs, conf, 0.0)
    uv_in = uv
    uv = np.where(obs[..., None], uv, 0.0)
    A = _rows(uv, Ks, cTws)                                      # (V,J,2,4)
    N = _normal(A)                                               # (V,J,4,4)
    n_obs = obs.sum(0)
    used = obs.copy()
    if noise_scale is not None and np.any(n_obs >= 3):
        X0 = _refit(A, N, conf, used, Ks, cTws)
        uvp0, z0 = _project(np.nan_to_num(X0), Ks, cTws)
        e0 = np.linalg.norm(uvp0 - uv, axis=-1)
        ok0 = obs & (n_obs >= 3)[None] & (z0 > 0) & np.all(np.isfinite(X0), -1)[None]
        if ok0.any():
            thresh_px = max(float(thresh_px), float(noise_scale) * float(np.median(e0[ok0])))

    # --- robust start: exhaustive RANSAC over view pairs
    if V >= 3 and np.any(n_obs >= 3):
        pairs = np.array(list(combinations(range(V), 2)))         # (P,2)
        Xp = _solve_normal(N[pairs[:, 0]] + N[pairs[:, 1]])         # (P,J,3) two-view DLTs
        uvp, z = _project(np.nan_to_num(Xp), Ks, cTws)              # (P,V,J,2), (P,V,J)
        err = np.linalg.norm(uvp - uv, axis=-1)
        front = z > 0
        inl = obs & front & (err < thresh_px)                      # (P,V,J)
        pj = np.arange(J)
        pi = np.arange(len(pairs))[:, None]
        pair_ok = (obs[pairs[:, 0]] & obs[pairs[:, 1]] & np.all(np.isfinite(Xp), -1)
                   & front[pi, pairs[:, 0, None], pj] & front[pi, pairs[:, 1, None], pj])   # (P,J)
        score = (conf * inl).sum(1)                                # (P,J)
        mean_err = (np.where(inl, err, 0.0).sum(1) / np.maximum(inl.sum(1), 1)) / thresh_px
        key = np.where(pair_ok, score - 1e-4 * mean_err, -np.inf)
        best = np.argmax(key, 0)                                   # (J,)
        cons = inl[best, :, pj].T                                  # (V,J)
        take = (n_obs >= 3) & np.isfinite(key[best, pj]) & (cons.sum(0) >= 2)
        used[:, take] = cons[:, take]

    # --- refit on the consensus set, then iterative rejection of the worst view
    X = _refit(A, N, conf, used, Ks, cTws)
    for _ in range(V):
        uvp, z = _project(np.nan_to_num(X), Ks, cTws)
        err = np.linalg.norm(uvp - uv, axis=-1)
        e = np.where(z > 0, err, np.inf)
        e = np.where(used, e, -np.inf)
        worst = np.argmax(e, 0)
        worst_e = e[worst, np.arange(J)]
        n_used = used.sum(0)
        drop = (worst_e > thresh_px) & (n_used > min_views)
        if not drop.any():
            break
        used[worst[drop], np.nonzero(drop)[0]] = False
        X_new = _refit(A, N, conf, used, Ks, cTws)
        X[drop] = X_new[drop]
    # final estimate on the kept views: homogeneous DLT by SVD (closed-form 3x3 solves above)
    enough = used.sum(0) >= 2
    if enough.any():
        X_svd = _refit(A[:, enough], N[:, enough], conf[:, enough], used[:, enough], Ks, cTws,
                       svd=True)
        ok = np.all(np.isfinite(X_svd), axis=1)
        X[np.nonzero(enough)[0][ok]] = X_svd[ok]

    uvp, z = _project(np.nan_to_num(X), Ks, cTws)
    n_used = used.sum(0)
    finite = np.all(np.isfinite(X), -1)
    in_front = np.all(~used | (z > 0), axis=0)
    valid = (n_used >= min_views) & finite & in_front
    X[~valid] = np.nan
    err = np.linalg.norm(uvp - uv_in, axis=-1)                 # NaN where the input uv is NaN
    reproj = np.where((z > 0) & valid[None], err, np.nan)
    return Triangulation(points=X, valid=valid, used=used, reproj_px=reproj, n_used=n_used)
