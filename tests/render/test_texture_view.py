"""render_jobs.texture_view (run as its own process, as the bench runs it): a result whose textures
hold a known colour function of the surface point, rendered by Cycles through known OpenCV
cameras, shows that function at every pixel — so the OpenCV → Blender camera conversion, the UV
orientation (v up, texture row 0 = v = 1) and the colour management (Standard: pixel = texture sRGB)
are all right. A flipped v, an AgX/Filmic view transform or a camera off by a pixel fails it."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from hoi_core.result import Result, View, write_result
from hoi_core.texture.atlas import unwrap
from hoi_core.texture.bake import push_pull, texels

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "texture"))
from texture_synth import box, look_at, render, smooth  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SIZE = 256
W, H = 96, 80


def painted(mesh, fn, size=SIZE):
    """``mesh`` unwrapped, and its texture painted with ``fn`` (world point -> sRGB) at every
    texel centre the charts cover (gutters filled from the charts)."""
    m = unwrap(mesh, size)
    pix, tri, bary = texels(m, size)
    P = np.einsum("ij,ijk->ik", bary, m.vertices.astype(np.float64)[m.faces[tri]])
    img = np.zeros((size * size, 3), np.float32)
    known = np.zeros(size * size, bool)
    img[pix], known[pix] = fn(P), True
    img = push_pull(img.reshape(size, size, 3), known.reshape(size, size))
    return m, np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8)


def cameras():
    """Two cameras with off-centre principal points and fx != fy, one of them low and rolled."""
    K1 = np.array([[150.0, 0, 51.3], [0, 150.0, 37.6], [0, 0, 1]])
    K2 = np.array([[170.0, 0, 44.0], [0, 140.0, 42.5], [0, 0, 1]])
    T1 = look_at((0.30, -0.22, 0.25), (0.0, 0.0, 0.0))
    T2 = look_at((-0.25, -0.30, -0.12), (0.02, 0.0, 0.0), up=(0.3, 0, 1))
    return [("a", K1, T1), ("b", K2, T2)]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("texview")
    hand = box(half=(0.03, 0.05, 0.04), n=4, centre=(-0.05, 0.0, 0.0))
    obj = box(half=(0.04, 0.04, 0.06), n=4, centre=(0.05, 0.01, 0.0))
    hm, htex = painted(hand, smooth)
    om, otex = painted(obj, lambda p: smooth(p[:, [1, 2, 0]] * 1.3))
    views = [View(n, W, H, K, T) for n, K, T in cameras()]
    res = Result(wTh=np.eye(4), hand=hm, object=om, hand_texture=htex, object_texture=otex, views=views,
                 source={"kind": "synthesis"})
    rdir = write_result(res, root / "result")
    extra = [{"name": "c", "K": cameras()[0][1].tolist(), "cTw": look_at((0.0, 0.05, 0.35)).tolist(),
              "width": W, "height": H, "modes": ["flat"]}]
    (root / "cams.json").write_text(json.dumps(extra))
    out = root / "out"
    cmd = [sys.executable, "-m", "render_jobs.texture_view", str(rdir), "--out", str(out), "--views", "a,1",
           "--cameras", str(root / "cams.json"), "--modes", "texture,flat",
           "--flat", "hand=0.8,0.5,0.3", "--flat", "object=0.2,0.4,0.9", "--samples", "16"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return {"out": out, "doc": json.loads((out / "renders.json").read_text()),
            "parts": [(hand, smooth), (obj, lambda p: smooth(p[:, [1, 2, 0]] * 1.3))]}


def _load(out, name):
    return np.asarray(Image.open(out / name))


def test_files_and_settings(rendered):
    doc = rendered["doc"]
    assert doc["settings"]["view_transform"] == "Standard"
    assert set(doc["files"]) == {"a", "b", "c"}
    assert set(doc["files"]["a"]) == {"texture", "flat", "part", "alpha"}
    assert set(doc["files"]["c"]) == {"flat", "part", "alpha"}       # per-camera modes
    rgba = _load(rendered["out"], "a_texture.png")
    assert rgba.shape == (H, W, 4) and rgba.dtype == np.uint8


@pytest.mark.parametrize("cam", [0, 1])
def test_texture_render_shows_the_painted_colours(rendered, cam):
    name, K, T = cameras()[cam]
    ref, own = render(rendered["parts"], K, T, W, H)
    out = rendered["out"]
    rgba = _load(out, f"{name}_texture.png") / 255.0
    alpha = _load(out, f"{name}_alpha.png")
    part = _load(out, f"{name}_part.png")
    # silhouettes and part ids where the exact z-buffer says (one pixel of anti-aliasing slack)
    for k, pid in ((0, 1), (1, 2)):
        a, b = part == pid, own == k
        assert b.sum() > 300
        assert (a & b).sum() / (a | b).sum() > 0.97, f"part {pid} silhouette IoU"
    assert ((alpha > 127) == (own >= 0)).mean() > 0.98
    # colours: interior pixels (fully covered, not at a part or face boundary)
    from scipy import ndimage

    inner = ndimage.binary_erosion(own >= 0, iterations=2) & (alpha == 255)
    edges = np.zeros_like(inner)
    for k in (0, 1):
        edges |= ndimage.binary_dilation(own == k, iterations=1) & ~ndimage.binary_erosion(own == k, iterations=1)
    inner &= ~edges
    assert inner.sum() > 1000
    err = np.abs(rgba[..., :3] - ref)[inner].max(1)
    assert np.median(err) < 0.02, np.median(err)
    assert np.percentile(err, 95) < 0.06, np.percentile(err, 95)


def test_flat_render_is_the_flat_srgb_colour(rendered):
    from scipy import ndimage

    out = rendered["out"]
    for name in ("a", "c"):
        rgba = _load(out, f"{name}_flat.png").astype(int)
        part = _load(out, f"{name}_part.png")
        alpha = _load(out, f"{name}_alpha.png")
        for pid, c in ((1, (0.8, 0.5, 0.3)), (2, (0.2, 0.4, 0.9))):
            sel = ndimage.binary_erosion(part == pid) & (alpha == 255)   # not where hand meets object
            assert sel.sum() > 100
            assert np.abs(rgba[sel][:, :3] - np.rint(np.array(c) * 255)).max() <= 1


def test_cli_errors_name_the_problem(tmp_path):
    res = Result(wTh=np.eye(4), hand=box(), views=[View("a", W, H, cameras()[0][1], cameras()[0][2])],
                 source={"kind": "synthesis"})
    rdir = write_result(res, tmp_path / "r")
    p = subprocess.run([sys.executable, "-m", "render_jobs.texture_view", str(rdir), "--out", str(tmp_path / "o")],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "hand has no texture" in p.stderr
