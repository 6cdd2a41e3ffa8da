"""A result folder textured end to end on synthetic views (no rendering): `texture_result` and
`hoi result texture` write format-2 meshes and PNGs that read back; `hoi result export` writes a glTF
binary whose UVs, vertices and texture survive the round trip; the built-in hand gets the same UV
layout in every pose; version-1 folders still read."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hoi_core.cli.main import main
from hoi_core.result import Result, View, read_result, write_png, write_result
from hoi_core.texture.atlas import unwrap, unwrap_hand
from hoi_core.texture.bake import texture_result
from hoi_core.texture.export import read_glb, write_glb
from texture_synth import box, intrinsics, look_at, render, smooth

W = H = 128


def _result(tmp_path, n_views=6):
    """A 'hand' box and an 'object' box beside it, seen by n_views cameras whose images are exact."""
    hand = box(half=(0.03, 0.02, 0.015), n=3, centre=(0.0, 0.0, 0.0))
    obj = box(half=(0.04, 0.04, 0.04), n=4, centre=(0.0, 0.09, 0.0))
    K = intrinsics(W, H, 140.0)
    wTh = np.eye(4)
    wTh[:3, 3] = (0.1, -0.05, 0.2)
    views = []
    for k, az in enumerate(np.linspace(0, 2 * np.pi, n_views, endpoint=False)):
        eye = wTh[:3, 3] + 0.45 * np.array([np.cos(az), np.sin(az), 0.5])
        T = look_at(eye, wTh[:3, 3] + (0, 0.045, 0))
        img, _ = render([(hand.transformed(wTh), smooth), (obj.transformed(wTh), smooth)], K, T, W, H,
                        background=(0.05, 0.05, 0.3))
        p = tmp_path / f"v{k}.png"
        write_png(p, np.rint(img * 255).astype(np.uint8))
        views.append(View(f"{k:02d}", W, H, K, T, p))
    return Result(wTh, hand=hand, object=obj, views=views, id="synthetic")


def test_texture_result_writes_format_2_and_reads_back(tmp_path):
    r = _result(tmp_path)
    out, stats, t = texture_result(r, size=128)
    assert set(stats) == {"hand", "object"} and all(s.seen_fraction > 0.5 for s in stats.values())
    assert r.hand.uv is None and r.hand_texture is None          # the input is left alone
    assert {"texture_unwrap_s", "texture_bake_s"} <= set(out.timings)
    folder = write_result(out, tmp_path / "res")
    doc = json.loads((folder / "result.json").read_text())
    assert doc["version"] == 2 and doc["hand"]["texture"] == "textures/hand.png"
    back = read_result(folder)
    for part in ("hand", "object"):
        m = getattr(back, part)
        assert m.uv is not None and m.vmap is not None and m.uv.shape == (len(m.vertices), 2)
        tex = np.asarray(__import__("PIL.Image", fromlist=["Image"]).open(getattr(back, f"{part}_texture")))
        assert tex.shape == (128, 128, 3)
        # texture colours at the surface points match the known colour function
        from hoi_core.texture.bake import texel_surface
        pix, P, _ = texel_surface(m, 128)
        got = tex.reshape(-1, 3)[pix] / 255.0
        assert np.median(np.abs(got - smooth(P + back.wTh[:3, 3])).max(1)) < 0.05


def test_gltf_round_trip_keeps_uvs_vertices_and_texture(tmp_path):
    r, _, _ = texture_result(_result(tmp_path), size=64)
    glb = tmp_path / "scene.glb"
    assert write_glb(r, glb) == 2
    back = read_glb(glb)
    assert set(back) == {"hand", "object"}
    for part in ("hand", "object"):
        m, g = r.mesh_w(part), back[part]
        np.testing.assert_allclose(np.asarray(g.vertices), m.vertices, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(g.faces), m.faces)
        np.testing.assert_allclose(np.asarray(g.visual.uv), m.uv, atol=1e-6)
        img = np.asarray(g.visual.material.baseColorTexture.convert("RGB"))
        np.testing.assert_array_equal(img, getattr(r, f"{part}_texture"))
    with pytest.raises(Exception, match=r"\.glb"):
        write_glb(r, tmp_path / "scene.gltf")


def test_cli_texture_and_export(tmp_path, capsys):
    folder = write_result(_result(tmp_path), tmp_path / "res")
    assert read_result(folder).hand.uv is None
    assert main(["result", "texture", str(folder), "--size", "64", "--out", str(tmp_path / "tex")]) == 0
    assert "of texels seen" in capsys.readouterr().out
    tex = read_result(tmp_path / "tex")
    assert tex.hand.uv is not None and tex.object_texture.is_file()
    # in place (no --out) replaces the folder, keeping its view images
    assert main(["result", "texture", str(folder), "--size", "64", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)        # --json (issue 17): one object, what the line says
    assert doc["out"] == str(folder) and doc["size"] == 64 and set(doc["seen_fraction"]) == {"hand", "object"}
    assert all(0 < f <= 1 for f in doc["seen_fraction"].values()) and doc["bake_s"] >= 0
    inplace = read_result(folder)
    assert inplace.object.uv is not None and all(v.image.is_file() for v in inplace.views)
    assert main(["result", "export", str(tmp_path / "tex"), "--out", str(tmp_path / "a.glb")]) == 0
    assert set(read_glb(tmp_path / "a.glb")) == {"hand", "object"}
    # an untextured result exports with flat materials
    capsys.readouterr()
    assert main(["result", "export", str(folder), "--frame", "hand", "--out", str(tmp_path / "b.glb"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"out": str(tmp_path / "b.glb"), "meshes": 2, "frame": "hand"}
    # bad input: a non-.glb name, a missing folder
    capsys.readouterr()
    assert main(["result", "export", str(folder), "--out", str(tmp_path / "c.obj")]) == 2
    assert ".glb" in capsys.readouterr().err
    assert main(["result", "texture", str(tmp_path / "nope")]) == 2
    for bad in ("0", "100000", "-5"):
        capsys.readouterr()
        assert main(["result", "texture", str(folder), "--size", bad]) == 2
        assert "--size must be an integer in [16, 8192]" in capsys.readouterr().err
    assert main(["reconstruct", str(folder), "--texture", "--texture-size", "0", "--out", str(tmp_path / "r")]) == 2
    assert "--texture-size" in capsys.readouterr().err and not (tmp_path / "r").exists()
    assert not (tmp_path / "c.obj").exists()


def test_builtin_hand_gets_one_layout_in_every_pose(tmp_path, monkeypatch):
    import torch

    from hoi_core.hand.model import HandModel
    from hoi_core.result import Mesh

    monkeypatch.setenv("HOI_CACHE_DIR", str(tmp_path / "cache"))
    hm = HandModel.builtin("right")
    pose = torch.zeros(2, 45)
    pose[1] = 0.4 * torch.randn(45, generator=torch.Generator().manual_seed(0))
    v = hm(hand_pose=pose).vertices.detach().numpy()
    a = unwrap_hand(Mesh(v[0], hm.faces), 256)
    assert list((tmp_path / "cache" / "uv").glob("hand-*.npz"))            # cached on disk
    b = unwrap_hand(Mesh(v[1], hm.faces), 256)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.uv, b.uv)
    np.testing.assert_allclose(b.vertices, v[1][b.vmap])
    # a corrupt cache file is recomputed, not trusted
    for p in (tmp_path / "cache" / "uv").glob("hand-*.npz"):
        p.write_bytes(b"not an npz")
    c = unwrap_hand(Mesh(v[1], hm.faces), 256)
    np.testing.assert_array_equal(c.uv, b.uv)
    # any other mesh is unwrapped as it is
    cube = box(n=3)
    np.testing.assert_array_equal(unwrap_hand(cube, 64).uv, unwrap(cube, 64).uv)


def test_version_1_results_still_read(tmp_path):
    folder = write_result(_result(tmp_path, n_views=2), tmp_path / "res")
    doc = json.loads((folder / "result.json").read_text())
    doc["version"] = 1
    for part in ("hand", "object"):
        doc[part].pop("texture", None)
    (folder / "result.json").write_text(json.dumps(doc))
    r = read_result(folder)
    assert r.hand.uv is None and r.hand_texture is None and len(r.views) == 2
