"""OpenCV -> Blender camera conversion, checked by projecting points through the Blender camera
(bpy_extras.object_utils.world_to_camera_view) and through K [R|t]."""
from __future__ import annotations

import numpy as np
import pytest

from addon_fixtures import look_at


def _blender_pixels(scene, cam_obj, points, w, h):
    import mathutils
    from bpy_extras.object_utils import world_to_camera_view

    out = []
    for p in points:
        ndc = world_to_camera_view(scene, cam_obj, mathutils.Vector(p))
        out.append((ndc.x * w, (1.0 - ndc.y) * h))  # Blender's origin is bottom-left
    return np.array(out)


@pytest.mark.parametrize("w, h, fx, fy, cx, cy", [
    (256, 256, 300.0, 300.0, 128.0, 128.0),
    (320, 240, 420.0, 380.0, 170.5, 110.25),   # fx != fy, off-centre principal point
    (200, 300, 260.0, 275.0, 90.0, 160.0),     # portrait
    (640, 360, 500.0, 520.0, 300.0, 200.0),
])
def test_projection_matches_opencv(registered, w, h, fx, fy, cx, cy):
    import bpy

    camera = registered.camera
    scene = bpy.context.scene
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    cTw = look_at((0.5, -0.4, 0.9), (0.0, 0.05, 0.1))
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    camera.apply_to_camera(cam, scene, K, cTw, w, h)
    bpy.context.view_layer.update()
    pts = np.random.default_rng(0).uniform(-0.15, 0.15, (50, 3)) + [0.0, 0.05, 0.1]
    pc = pts @ cTw[:3, :3].T + cTw[:3, 3]
    uv = pc @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    err = np.abs(_blender_pixels(scene, cam, pts, w, h) - uv).max()
    assert err < 1e-3, err  # exact up to float32
    # the camera holds the renderer's own conversion (render_jobs.compat): the principal point as
    # shifts in image widths, the horizontal sensor fit, fx != fy as the scene's pixel aspect
    from render_jobs import compat

    ref = compat.opencv_to_blender_camera(K, cTw, w, h)
    d = cam.data
    assert d.sensor_fit == ref["sensor_fit"] == "HORIZONTAL"
    assert ref["shift_x"] == pytest.approx((w / 2 - cx) / w) and ref["shift_y"] == pytest.approx((cy - h / 2) * (fx / fy) / w)
    got = (d.lens, d.sensor_width, d.shift_x, d.shift_y, scene.render.pixel_aspect_x, scene.render.pixel_aspect_y)
    want = (ref["lens"], ref["sensor_width"], ref["shift_x"], ref["shift_y"], ref["pixel_aspect_x"], ref["pixel_aspect_y"])
    assert got == pytest.approx(want, rel=1e-6, abs=1e-7)
    # and back: the Blender camera gives the same K and cTw
    K2, cTw2, w2, h2 = camera.camera_to_opencv(cam, scene)
    assert (w2, h2) == (w, h)
    np.testing.assert_allclose(K2, K, atol=1e-3)
    np.testing.assert_allclose(cTw2, cTw, atol=1e-5)


def test_conversion_function_pure():
    from hoi_toolkit import camera  # imported by the session fixture's sys.path

    K = np.array([[400.0, 0, 100.0], [0, 400.0, 80.0], [0, 0, 1]])
    p = camera.opencv_to_blender(K, np.eye(4), 200, 160)
    # identity cTw: the Blender camera looks down world +z (its -z) with its +y along world -y
    M = p["matrix_world"]
    np.testing.assert_allclose(M[:3, 2], [0, 0, -1])
    np.testing.assert_allclose(M[:3, 1], [0, -1, 0])
    assert p["lens"] == pytest.approx(400 * 36 / 200)
    assert p["shift_x"] == pytest.approx(0.0) and p["shift_y"] == pytest.approx(0.0)
    assert (p["resolution_x"], p["resolution_y"], p["sensor_fit"]) == (200, 160, "HORIZONTAL")
    # the renderer's checks hold in the add-on too: no skew, positive focal lengths
    with pytest.raises(ValueError, match="skew"):
        camera.opencv_to_blender([[400.0, 2.0, 100.0], [0, 400.0, 80.0], [0, 0, 1]], np.eye(4), 200, 160)
    with pytest.raises(ValueError, match="positive focal"):
        camera.opencv_to_blender([[0.0, 0, 100.0], [0, 400.0, 80.0], [0, 0, 1]], np.eye(4), 200, 160)
