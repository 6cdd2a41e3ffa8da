"""hoi_core.result (no bpy): write/read round trip, validation, atomic writes, PLY, from-frame, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hoi_core import result as R
from hoi_core.cli.main import main

from addon_fixtures import make_frame, make_result, write_ply


def test_round_trip(tmp_path):
    out, res = make_result(tmp_path)
    back = R.read_result(out)
    assert back.id == res.id and back.side == "right"
    np.testing.assert_allclose(back.wTh, res.wTh)
    np.testing.assert_array_equal(back.hand.faces, res.hand.faces)
    np.testing.assert_allclose(back.hand.vertices, res.hand.vertices, atol=1e-7)
    np.testing.assert_array_equal(back.hand.colors, res.hand.colors)
    np.testing.assert_allclose(back.mesh_w("hand").vertices, res.mesh_w("hand").vertices, atol=1e-6)
    assert back.hand_params["hand_pose"] == pytest.approx(res.hand_params["hand_pose"])
    np.testing.assert_allclose(back.joints_w, res.joints_w)
    assert [v.name for v in back.views] == ["00", "01", "02"]
    assert back.views[1].image.read_bytes() == res.views[1].image.read_bytes()
    assert back.views[1].image.parent == out / "views"
    np.testing.assert_allclose(back.views[1].K, res.views[1].K)
    assert [pv.view for pv in back.per_view] == ["00", "01"]
    assert back.per_view[0].object is None and back.per_view[1].hand is None
    doc = json.loads((out / "result.json").read_text())
    assert doc["format"] == "hoi-result" and doc["version"] == R.VERSION == 2
    assert doc["versions"]["hoi_toolkit"]
    assert back.object_category == "box"
    # reading result.json directly works too
    assert R.read_result(out / "result.json").id == res.id


def test_projection_convention(tmp_path):
    out, res = make_result(tmp_path)
    v = R.read_result(out).views[0]
    # the wrist projects near the image centre (the cameras look at it)
    uv = v.project(res.joints_w[:1])[0]
    assert np.allclose(uv, [v.K[0, 2], v.K[1, 2]], atol=1e-6)


def test_refuses_non_empty_out_and_overwrites_atomically(tmp_path):
    out, res = make_result(tmp_path)
    with pytest.raises(R.InputError, match="not empty"):
        R.write_result(res, out)
    res.id = "second"
    R.write_result(res, out, overwrite=True)
    assert R.read_result(out).id == "second"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_failed_write_leaves_nothing(tmp_path):
    _, res = make_result(tmp_path)
    res.views[0].image = tmp_path / "missing.png"
    with pytest.raises(R.ResultError, match=r"views\[0\]\.image"):
        R.write_result(res, tmp_path / "never")
    assert not (tmp_path / "never").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d.update(version=3), "version"),
    (lambda d: d["views"][1].update(K=[[1, 0, 0], [0, 1, 0]]), r"views\[1\]\.K"),
    (lambda d: d["views"][0]["cTw"][0].__setitem__(0, float("nan")), r"views\[0\]\.cTw"),
    (lambda d: d["views"][0].update(width=-3), r"views\[0\]\.width"),
    (lambda d: d["wTh"][0].__setitem__(0, 2.0), "wTh"),
    (lambda d: d["hand"].update(mesh_h="meshes/nope.npz"), "hand.mesh_h"),
    (lambda d: d["hand"].update(mesh_h="../outside.npz"), "inside the result folder"),
    (lambda d: d["hand"]["params"].update(betas=[0.0] * 3), "hand.params.betas"),
    (lambda d: d["per_view"][0].update(view="99"), r"per_view\[0\]\.view"),
    (lambda d: d.pop("wTh"), "wTh"),
])
def test_malformed_json_is_named(result_dir, mutate, match):
    out, _ = result_dir
    doc = json.loads((out / "result.json").read_text())
    mutate(doc)
    (out / "result.json").write_text(json.dumps(doc))
    with pytest.raises(R.ResultError, match=match):
        R.read_result(out)


def test_world_mesh_must_match_hand_frame(result_dir):
    out, res = result_dir
    m = res.mesh_w("object")
    np.savez(out / "meshes" / "object_w.npz", vertices=m.vertices + 0.01, faces=m.faces)
    with pytest.raises(R.ResultError, match="object.mesh_w.*differs from wTh"):
        R.read_result(out)


def test_broken_files(tmp_path, result_dir):
    out, _ = result_dir
    with pytest.raises(R.ResultError, match="no result.json"):
        R.read_result(tmp_path / "nowhere")
    (out / "result.json").write_text("{ not json")
    with pytest.raises(R.ResultError, match="not valid JSON"):
        R.read_result(out)
    (out / "meshes" / "hand_h.npz").write_bytes(b"garbage")
    with pytest.raises(R.ResultError, match="cannot read mesh"):
        R.load_mesh_npz(out / "meshes" / "hand_h.npz")
    np.savez(out / "meshes" / "hand_h.npz", vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 5]]))
    with pytest.raises(R.ResultError, match="out of range"):
        R.load_mesh_npz(out / "meshes" / "hand_h.npz")


def test_validate_in_memory(tmp_path):
    _, res = make_result(tmp_path)
    res.hand = None
    res.object = None
    with pytest.raises(R.ResultError, match="at least one"):
        R.validate(res)


@pytest.mark.parametrize("binary", [True, False])
def test_read_ply(tmp_path, binary):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3]])
    col = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]])
    write_ply(tmp_path / "m.ply", v, f, binary=binary, colors=col)
    m = R.read_ply(tmp_path / "m.ply")
    np.testing.assert_allclose(m.vertices, v)
    np.testing.assert_array_equal(m.faces, f)
    np.testing.assert_array_equal(m.colors, col)
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n"
                                       b"property float x\nproperty float y\nproperty float z\nend_header\n\x00")
    with pytest.raises(R.ResultError, match="bad.ply"):
        R.read_ply(tmp_path / "bad.ply")


def test_from_frame(tmp_path):
    frame, src = make_frame(tmp_path)
    res = R.from_frame(frame)
    assert res.id == "000007" and res.source["kind"] == "ground-truth"
    np.testing.assert_allclose(res.mesh_w("hand").vertices, src.mesh_w("hand").vertices, atol=1e-6)
    np.testing.assert_allclose(res.joints_w, src.joints_w, atol=1e-9)
    assert res.hand_params["betas"] == pytest.approx(src.hand_params["betas"])
    assert [v.name for v in res.views] == ["00", "01", "02"]
    assert res.hand_material["base_color"] == pytest.approx([0.7, 0.45, 0.35])


def test_cli_from_frame(tmp_path, capsys):
    frame, src = make_frame(tmp_path)
    out = tmp_path / "gt"
    assert main(["result", "from-frame", str(frame), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    back = R.read_result(out)
    np.testing.assert_allclose(back.mesh_w("object").vertices, src.mesh_w("object").vertices, atol=1e-6)
    assert (out / "views" / "02.png").is_file()
    assert main(["result", "check", str(out)]) == 0
    # a second export into the same folder is refused, an overwrite works
    assert main(["result", "from-frame", str(frame), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["result", "from-frame", str(frame), "--out", str(out), "--overwrite"]) == 0


def test_cli_from_frame_errors(tmp_path, capsys):
    frame, _ = make_frame(tmp_path)
    (frame / "meshes" / "object.ply").unlink()
    assert main(["result", "from-frame", str(frame), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "object.ply" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
    assert main(["result", "from-frame", str(tmp_path / "nope"), "--out", str(tmp_path / "y")]) == 2
    assert "FRAME_DIR" in capsys.readouterr().err
