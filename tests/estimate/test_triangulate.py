"""Multi-view triangulation (hoi_core.estimate.triangulate): exact, noisy, outliers, missing views,
points behind cameras, input errors. Synthetic OpenCV cameras on a ring, deterministic seeds."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.errors import InputError
from hoi_core.estimate.triangulate import Triangulation, reprojection_errors, triangulate
from hoi_core.geometry.camera import project_world
from hoi_core.geometry.transforms import look_at_cTw

F_PX, SIZE = 300.0, 256


def ring(n=8, radius=0.6, target=(0.0, 0.0, 0.0)):
    Ks, Ts = [], []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([radius * np.cos(a), radius * np.sin(a), 0.3 if i % 2 else 0.1]) + target
        Ts.append(look_at_cTw(eye, target))
        Ks.append(np.array([[F_PX, 0, SIZE / 2], [0, F_PX, SIZE / 2], [0, 0, 1.0]]))
    return np.stack(Ks), np.stack(Ts)


def project_all(X, Ks, Ts):
    return np.stack([project_world(K, T, X) for K, T in zip(Ks, Ts)])


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.1, 0.1, (21, 3))
    Ks, Ts = ring()
    return X, Ks, Ts, project_all(X, Ks, Ts)


def test_exact_on_noise_free_projections(scene):
    X, Ks, Ts, uv = scene
    tri = triangulate(uv, np.ones(uv.shape[:2]), Ks, Ts)
    assert isinstance(tri, Triangulation)
    assert tri.points.shape == (21, 3) and tri.used.shape == (8, 21) and tri.reproj_px.shape == (8, 21)
    assert tri.valid.all() and tri.used.all() and np.all(tri.n_used == 8)
    assert np.abs(tri.points - X).max() < 1e-6
    assert np.nanmax(tri.reproj_px) < 1e-5
    # the helper agrees with the camera module's projection
    err = reprojection_errors(X + [0.001, 0, 0], uv, Ks, Ts)
    ref = np.linalg.norm(project_all(X + [0.001, 0, 0], Ks, Ts) - uv, axis=-1)
    assert np.allclose(err, ref) and err.max() > 0.5


def test_noise_one_pixel(scene):
    X, Ks, Ts, uv = scene
    rng = np.random.default_rng(1)
    tri = triangulate(uv + rng.normal(0, 1.0, uv.shape), np.ones(uv.shape[:2]), Ks, Ts)
    err_mm = np.linalg.norm(tri.points - X, axis=1) * 1000
    # 1 px is ~2 mm at 0.6 m with f = 300 px; 8 views average it down
    assert tri.valid.all() and err_mm.mean() < 2.0 and err_mm.max() < 5.0
    assert np.nanmedian(tri.reproj_px) < 1.5


def test_one_outlier_view_per_joint_is_rejected(scene):
    X, Ks, Ts, uv = scene
    rng = np.random.default_rng(2)
    bad_view = rng.integers(0, 8, 21)
    ang = rng.uniform(0, 2 * np.pi, 21)
    for noise in (0.0, 0.5):
        u = uv + rng.normal(0, noise, uv.shape)
        u[bad_view, np.arange(21)] += 40.0 * np.stack([np.cos(ang), np.sin(ang)], 1)
        tri = triangulate(u, np.ones(uv.shape[:2]), Ks, Ts)
        err_mm = np.linalg.norm(tri.points - X, axis=1) * 1000
        assert tri.valid.all()
        if noise == 0:
            assert err_mm.max() < 1e-6
        else:   # as good as leaving the bad view out by hand
            assert err_mm.mean() < 1.0 and err_mm.max() < 2.5, err_mm
            clean = np.ones(uv.shape[:2])
            clean[bad_view, np.arange(21)] = 0.0
            assert np.abs(tri.points - triangulate(u, clean, Ks, Ts).points).max() < 1e-9
        assert not tri.used[bad_view, np.arange(21)].any()      # the displaced view is unused
        assert np.all(tri.n_used == 7)
        assert np.all(tri.reproj_px[bad_view, np.arange(21)] > 30)


def test_outlier_rejected_with_three_views_and_low_confidence_outlier(scene):
    X, Ks, Ts, uv = scene
    u = uv[:3].copy()
    u[1, :, 1] += 40.0
    conf = np.ones((3, 21))
    conf[1] = 0.3                      # a less confident wrong detection
    tri = triangulate(u, conf, Ks[:3], Ts[:3])
    assert tri.valid.all() and not tri.used[1].any()
    assert np.abs(tri.points - X).max() < 1e-6


def test_fewer_than_two_views_invalid_and_zero_confidence_ignored(scene):
    X, Ks, Ts, uv = scene
    u = uv.copy()
    conf = np.ones((8, 21))
    conf[1:, 3] = 0.0                  # joint 3: one view only
    conf[:, 4] = 0.0                   # joint 4: no view
    conf[2, 5] = 0.0                   # joint 5: view 2 ignored ...
    u[2, 5] = (1e4, -1e4)              # ... so its garbage detection does not matter
    conf[3, 6] = 0.04                  # below min_conf: ignored too
    u[3, 6] = np.nan
    conf[:2, 7] = 0.0
    conf[2:, 7] = 0.2                  # low but usable confidences still triangulate
    tri = triangulate(u, conf, Ks, Ts)
    assert not tri.valid[3] and not tri.valid[4]
    assert np.all(np.isnan(tri.points[[3, 4]])) and np.all(np.isnan(tri.reproj_px[:, [3, 4]]))
    assert tri.n_used[3] <= 1 and tri.n_used[4] == 0
    ok = np.setdiff1d(np.arange(21), [3, 4])
    assert tri.valid[ok].all() and np.abs(tri.points[ok] - X[ok]).max() < 1e-6
    assert not tri.used[2, 5] and not tri.used[3, 6] and tri.n_used[5] == 7 and tri.n_used[7] == 6
    assert np.isnan(tri.reproj_px[3, 6])          # NaN input stays NaN in the error table
    # min_views = 3 makes a two-view joint invalid
    conf2 = np.zeros((8, 21))
    conf2[:2] = 1.0
    assert not triangulate(uv, conf2, Ks, Ts, min_views=3).valid.any()
    assert triangulate(uv, conf2, Ks, Ts, min_views=2).valid.all()


def test_points_behind_a_camera(scene):
    X, Ks, Ts, uv = scene
    # camera 8 sits inside the ring looking away from the points: they are behind it; its
    # "detections" are what the pinhole formula gives for z < 0 (the mirrored projection)
    T_away = look_at_cTw([0.0, 0.0, 0.4], [0.3, 0.2, 2.0])
    Xc = X @ T_away[:3, :3].T + T_away[:3, 3]
    assert np.all(Xc[:, 2] < 0)
    uv_away = Xc[:, :2] / Xc[:, 2:] * F_PX + SIZE / 2
    Ks9 = np.concatenate([Ks, Ks[:1]])
    Ts9 = np.concatenate([Ts, T_away[None]])
    uv9 = np.concatenate([uv, uv_away[None]])
    conf = np.ones((9, 21))
    tri = triangulate(uv9, conf, Ks9, Ts9)
    assert tri.valid.all() and np.abs(tri.points - X).max() < 1e-6
    assert not tri.used[8].any() and np.all(np.isnan(tri.reproj_px[8]))
    # a joint seen by one real camera plus the camera it is behind: not triangulable
    conf[1:8, 0] = 0.0
    tri = triangulate(uv9, conf, Ks9, Ts9)
    assert not tri.valid[0] and np.isnan(tri.points[0]).all() and tri.valid[1:].all()


def test_views_with_different_intrinsics_and_two_views(scene):
    X, _Ks, Ts, _uv = scene
    Ks = np.stack([np.array([[f, 0, 100.0 + f / 10], [0, f * 1.1, 90.0], [0, 0, 1]])
                   for f in np.linspace(200, 600, 8)])
    uv = project_all(X, Ks, Ts)
    tri = triangulate(uv, np.ones((8, 21)), Ks, Ts)
    assert tri.valid.all() and np.abs(tri.points - X).max() < 1e-6
    tri2 = triangulate(uv[[0, 3]], np.ones((2, 21)), Ks[[0, 3]], Ts[[0, 3]])   # no RANSAC with 2 views
    assert tri2.valid.all() and np.abs(tri2.points - X).max() < 1e-6


def test_input_errors(scene):
    X, Ks, Ts, uv = scene
    conf = np.ones((8, 21))
    with pytest.raises(InputError, match="at least one view"):
        triangulate(np.zeros((0, 21, 2)), np.zeros((0, 21)), np.zeros((0, 3, 3)), np.zeros((0, 4, 4)))
    with pytest.raises(InputError, match=r"uv must have shape \(V,J,2\)"):
        triangulate(uv[..., :1], conf, Ks, Ts)
    with pytest.raises(InputError, match="conf must have shape"):
        triangulate(uv, conf[:, :5], Ks, Ts)
    with pytest.raises(InputError, match="Ks must have shape"):
        triangulate(uv, conf, Ks[:3], Ts)
    with pytest.raises(InputError, match="cTws must have shape"):
        triangulate(uv, conf, Ks, Ts[:, :3])
    bad = Ts.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(InputError, match=r"cTws of view\(s\) \[2\] contain NaN"):
        triangulate(uv, conf, Ks, bad)
    badK = Ks.copy()
    badK[0, 0, 0] = -1
    with pytest.raises(InputError, match="fx, fy > 0"):
        triangulate(uv, conf, badK, Ts)
    with pytest.raises(InputError, match=r"conf must lie in \[0, 1\]"):
        triangulate(uv, conf * 2, Ks, Ts)
    with pytest.raises(InputError, match="min_views"):
        triangulate(uv, conf, Ks, Ts, min_views=1)
    with pytest.raises(InputError, match="points must have shape"):
        reprojection_errors(X[:, :2], uv, Ks, Ts)


def test_noise_scale_adapts_the_threshold_to_noisy_keypoints(scene):
    """With 12 px keypoints a fixed 6 px threshold drops views until two are left; the adaptive one
    keeps the views and still rejects a gross outlier view."""
    X, Ks, Ts, uv = scene
    rng = np.random.default_rng(3)
    noisy = uv + rng.normal(0, 12.0, uv.shape)
    noisy[2] += 150.0                                   # one view is wrong everywhere
    conf = np.ones(uv.shape[:2])
    fixed = triangulate(noisy, conf, Ks, Ts)
    adapt = triangulate(noisy, conf, Ks, Ts, noise_scale=2.0)
    e_fixed = np.linalg.norm(fixed.points - X, axis=1).mean()
    e_adapt = np.linalg.norm(adapt.points - X, axis=1).mean()
    assert adapt.n_used.mean() > fixed.n_used.mean() + 2
    assert not adapt.used[2].any()                      # the outlier view still goes
    assert e_adapt < 0.8 * e_fixed, (e_adapt, e_fixed)
    # good keypoints keep the fixed threshold: the same answer as without noise_scale
    clean = uv + rng.normal(0, 0.5, uv.shape)
    a, b = triangulate(clean, conf, Ks, Ts), triangulate(clean, conf, Ks, Ts, noise_scale=2.0)
    assert np.array_equal(a.used, b.used) and np.allclose(a.points, b.points)
    with pytest.raises(InputError, match="noise_scale"):
        triangulate(uv, conf, Ks, Ts, noise_scale=0.0)
