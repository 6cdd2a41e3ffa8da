import numpy as np

from hoi_core.geometry import camera, transforms


def test_project_backproject_roundtrip_and_pixel_centres():
    K = camera.intrinsics(500.0, 400.0, 320.0, 240.0)
    pts = np.array([[0.0, 0.0, 2.0], [0.1, -0.2, 1.5], [-0.3, 0.25, 3.0]])
    uv, z = camera.project(K, pts, return_depth=True)
    np.testing.assert_allclose(uv[0], [320.0, 240.0])
    np.testing.assert_allclose(uv[1], [500 * 0.1 / 1.5 + 320, 400 * -0.2 / 1.5 + 240])
    np.testing.assert_allclose(camera.backproject(K, uv, z), pts, atol=1e-12)
    assert np.isnan(camera.project(K, [[0, 0, -1.0]])).all()
    c = camera.pixel_centers(4, 3)
    np.testing.assert_allclose(c[0, 0], [0.5, 0.5])
    np.testing.assert_allclose(c[2, 3], [3.5, 2.5])
    np.testing.assert_allclose(camera.scale_K(K, 0.5)[:2, 2], [160, 120])


def test_transforms_compose_inverse():
    R = transforms.axis_angle_to_matrix([0.3, -0.2, 0.5])
    wTh = transforms.make(R, [0.1, 0.2, 0.3])
    cTw = transforms.make(transforms.axis_angle_to_matrix([0.0, 1.0, 0.0]), [0, 0, 1.0])
    cTh = transforms.compose(cTw, wTh)
    p = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(transforms.apply(cTh, p), transforms.apply(cTw, transforms.apply(wTh, p)))
    np.testing.assert_allclose(transforms.inverse(wTh) @ wTh, np.eye(4), atol=1e-12)
    S = transforms.make(R, [1, 2, 3], s=2.5)
    np.testing.assert_allclose(transforms.inverse(S) @ S, np.eye(4), atol=1e-12)
    assert transforms.is_rigid(wTh) and not transforms.is_rigid(S)
