"""OpenCV ↔ Blender camera conversion (projecting known points both ways) and the file encoders."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.scene import spec as S
from render_jobs import compat, exr, writer


def _cam(width, height, fx, fy, cx, cy, eye, target):
    K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    return K, np.asarray(S.look_at_cTw(eye, target))


CASES = [
    (64, 64, 70.0, 70.0, 32.0, 32.0),
    (160, 96, 150.0, 150.0, 71.3, 55.8),   # landscape, off-centre principal point
    (90, 140, 120.0, 120.0, 47.0, 66.0),   # portrait
    (128, 128, 140.0, 110.0, 60.0, 70.0),  # fx != fy (pixel aspect)
    (128, 128, 100.0, 130.0, 64.0, 64.0),
]


@pytest.mark.parametrize("case", CASES)
def test_blender_camera_projects_points_like_K(case):
    import bpy
    from bpy_extras.object_utils import world_to_camera_view
    import mathutils

    W, H, fx, fy, cx, cy = case
    K, cTw = _cam(W, H, fx, fy, cx, cy, [0.4, -0.3, 0.5], [0.0, 0.05, 0.1])
    compat.reset_scene()
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    compat.apply_camera(scene, cam, K, cTw, W, H)
    scene.camera = cam
    rng = np.random.default_rng(0)
    pts = np.array([0.0, 0.05, 0.1]) + rng.normal(scale=0.1, size=(50, 3))
    uv, z = writer.project(K, cTw, pts)
    for p, (u, v), zz in zip(pts, uv, z):
        ndc = world_to_camera_view(scene, cam, mathutils.Vector(p.tolist()))
        assert ndc.x * W == pytest.approx(u, abs=1e-3)
        assert (1.0 - ndc.y) * H == pytest.approx(v, abs=1e-3)  # Blender y up, row 0 at the top
        assert ndc.z == pytest.approx(zz, abs=1e-5)  # camera z in metres
    # and back: the Blender camera's -z axis is the OpenCV +z axis
    Mw = np.asarray(cam.matrix_world)
    assert np.allclose(-Mw[:3, 2], cTw[2, :3], atol=1e-6)
    assert np.allclose(Mw[:3, 3], -cTw[:3, :3].T @ cTw[:3, 3], atol=1e-6)


def test_camera_conversion_rejects_skew_and_bad_focal():
    cTw = np.eye(4)
    with pytest.raises(ValueError, match="skew"):
        compat.opencv_to_blender_camera([[10, 1, 5], [0, 10, 5], [0, 0, 1]], cTw, 10, 10)
    with pytest.raises(ValueError, match="focal"):
        compat.opencv_to_blender_camera([[0, 0, 5], [0, 10, 5], [0, 0, 1]], cTw, 10, 10)


def test_exr_writer_and_reader_match_openexr(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(1)
    z = rng.random((33, 21)).astype(np.float32)
    z[5:9] = 0.0
    for codec in ("ZIP", "NONE"):
        p = str(tmp_path / f"d_{codec}.exr")
        exr.write(p, {"Z": z, "X": -z}, codec)
        with OpenEXR.File(p, separate_channels=True) as f:
            ch = {n: c.pixels for n, c in f.parts[0].channels.items()}
        assert np.array_equal(ch["Z"], z) and np.array_equal(ch["X"], -z)
        assert np.array_equal(exr.read_channels(p)["Z"], z)
    p = str(tmp_path / "ox.exr")
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Y": z.astype(np.float16)}).write(p)
    assert np.array_equal(exr.read_channels(p)["Y"], z.astype(np.float16).astype(np.float32))
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"nope")
    with pytest.raises(exr.ExrError, match="not an OpenEXR"):
        exr.read_channels(bad)


def test_png_and_ply_writers_read_back(tmp_path):
    from PIL import Image
    import trimesh

    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)
    m = rng.integers(0, 5, (17, 23), dtype=np.uint8)
    writer.write_png(str(tmp_path / "a.png"), rgb, srgb=True)
    writer.write_png(str(tmp_path / "m.png"), m)
    assert np.array_equal(np.array(Image.open(tmp_path / "a.png")), rgb)
    im = Image.open(tmp_path / "m.png")
    assert im.mode == "L" and np.array_equal(np.array(im), m)
    v = rng.random((10, 3)).astype(np.float32)
    f = rng.integers(0, 10, (7, 3))
    writer.write_ply(str(tmp_path / "x.ply"), v, f)
    t = trimesh.load(tmp_path / "x.ply", process=False)
    assert np.allclose(t.vertices, v) and np.array_equal(t.faces, f)


def test_srgb_encoding_matches_the_standard_curve():
    lin = np.array([0.0, 0.0031308, 0.18, 1.0, 2.0, -1.0])
    assert writer.srgb_encode(lin).tolist() == [0, 10, 118, 255, 255, 0]
    # decoding the 8-bit values recovers linear values to within half a code step
    x = np.linspace(0, 1, 1001)
    s = writer.srgb_encode(x) / 255.0
    dec = np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)
    enc_exact = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    assert np.abs(s - enc_exact).max() <= 0.5 / 255 + 1e-9
    assert np.all(np.diff(dec) >= 0)
