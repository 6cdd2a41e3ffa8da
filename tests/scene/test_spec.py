"""SceneSpec schema: round trip, validation errors naming the field, meshes, example spec."""
from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hoi_core.errors import InputError
from hoi_core.scene import spec
from hoi_core.scene.spec import SpecError


@pytest.fixture()
def example(tmp_path):
    return spec.example_spec(tmp_path / "ex", n_cameras=4), tmp_path / "ex" / "scene.json"


def test_round_trip_is_exact(example, tmp_path):
    s, path = example
    back = spec.load(path, check_meshes=True)
    assert back == s
    spec.save(back, tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()
    assert json.loads(path.read_text())["version"] == 1


def test_save_accepts_numpy_and_normalises(example, tmp_path):
    s, _ = example
    s = copy.deepcopy(s)
    s["cameras"][0]["cTw"] = np.asarray(s["cameras"][0]["cTw"], dtype=np.float64)
    s["hand"]["hand_pose"] = np.zeros(45, np.float32)
    s["seed"] = np.int64(7)
    out = spec.save(s, tmp_path / "np.json")
    assert isinstance(out["cameras"][0]["cTw"], list) and out["seed"] == 7
    assert spec.load(tmp_path / "np.json") == out


def _bad(s, field, mutate):
    s = copy.deepcopy(s)
    mutate(s)
    with pytest.raises(SpecError) as ei:
        spec.validate(s)
    assert ei.value.field == field, str(ei.value)
    assert field in str(ei.value)
    return ei.value


@pytest.mark.parametrize("field,mutate", [
    ("version", lambda s: s.update(version=2)),
    ("version", lambda s: s.pop("version")),
    ("cameras", lambda s: s.pop("cameras")),
    ("hand.wTh", lambda s: s["hand"].pop("wTh")),
    ("cameras[3].K", lambda s: s["cameras"][3].pop("K")),
    ("cameras[3].K[0][0]", lambda s: s["cameras"][3]["K"][0].__setitem__(0, float("nan"))),
    ("cameras[3].K", lambda s: s["cameras"][3].__setitem__("K", [[1, 0, 0], [0, 1, 0]])),
    ("cameras[2].cTw", lambda s: s["cameras"][2]["cTw"][0].__setitem__(0, 2.0)),
    ("cameras[1].width", lambda s: s["cameras"][1].__setitem__("width", 0)),
    ("cameras[1].name", lambda s: s["cameras"][1].__setitem__("name", s["cameras"][0]["name"])),
    ("hand.hand_pose", lambda s: s["hand"].__setitem__("hand_pose", [0.0] * 44)),
    ("hand.betas[4]", lambda s: s["hand"]["betas"].__setitem__(4, float("inf"))),
    ("hand.joints_h", lambda s: s["hand"].__setitem__("joints_h", s["hand"]["joints_h"][:20])),
    ("hand.side", lambda s: s["hand"].__setitem__("side", "middle")),
    ("hand.mesh", lambda s: s["hand"].__setitem__("mesh", "/abs/hand.npz")),
    ("object.wTo", lambda s: s["object"].__setitem__("wTo", [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])),
    ("object.material.base_color[1]", lambda s: s["object"]["material"]["base_color"].__setitem__(1, 1.5)),
    ("object.material.texture.kind", lambda s: s["object"]["material"]["texture"].__setitem__("kind", "marble")),
    ("table.material.texture.image", lambda s: s["table"]["material"]["texture"].__setitem__("image", "skimage:nope")),
    ("distractors[0].mesh", lambda s: s["distractors"][0].pop("mesh")),
    ("lights[1].type", lambda s: s["lights"][1].__setitem__("type", "LASER")),
    ("lights[0].energy", lambda s: s["lights"][0].__setitem__("energy", -1.0)),
    ("world.image", lambda s: s["world"].__setitem__("image", "coffee.png")),
    ("render.denoise", lambda s: s["render"].__setitem__("denoise", 1)),
    ("render.samples", lambda s: s["render"].__setitem__("samples", 0)),
    ("colour", lambda s: s.__setitem__("colour", 1)),
    ("meta", lambda s: s.__setitem__("meta", {"x": float("nan")})),
])
def test_validation_names_the_field(example, field, mutate):
    s, _ = example
    _bad(s, field, mutate)


def test_table_may_be_null_and_lists_empty(example):
    s, _ = example
    s = copy.deepcopy(s)
    s["table"] = None
    s["distractors"] = []
    s["lights"] = []
    assert spec.validate(s)["table"] is None


def test_load_errors_name_file_and_field(example, tmp_path):
    s, path = example
    text = path.read_text().replace('"strength": 0.5', '"strength": NaN')
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    with pytest.raises(SpecError) as ei:
        spec.load(bad)
    assert ei.value.field == "world.strength" and str(bad) in str(ei.value)
    assert isinstance(ei.value, InputError)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(SpecError, match="not valid JSON"):
        spec.load(tmp_path / "broken.json")
    with pytest.raises(SpecError, match="cannot read"):
        spec.load(tmp_path / "missing.json")


def test_missing_mesh_file_is_reported(example):
    s, path = example
    os.remove(path.parent / "object.npz")
    spec.load(path)  # schema only
    with pytest.raises(SpecError) as ei:
        spec.load(path, check_meshes=True)
    assert ei.value.field == "object.mesh"


def test_invalid_spec_is_not_written(example, tmp_path):
    s, _ = example
    s = copy.deepcopy(s)
    s["cameras"][0]["K"][2][2] = 2.0
    out = tmp_path / "out" / "scene.json"
    with pytest.raises(SpecError):
        spec.save(s, out)
    assert not out.exists()
    assert not out.parent.exists() or os.listdir(out.parent) == []


def test_mesh_npz_stdlib_matches_numpy(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)).astype(np.float32)
    f = rng.integers(0, 50, size=(30, 3)).astype(np.int32)
    uv = rng.random((50, 2)).astype(np.float32)
    spec.write_mesh_npz(tmp_path / "m.npz", v, f, uv)
    z = np.load(tmp_path / "m.npz")
    assert z["vertices"].dtype == np.float32 and z["faces"].dtype == np.int32
    np.testing.assert_array_equal(z["vertices"], v)
    np.testing.assert_array_equal(z["faces"], f)
    np.testing.assert_array_equal(z["uv"], uv)
    # files numpy writes are read by the standard-library reader
    np.savez(tmp_path / "n.npz", vertices=v, faces=f)
    back = spec.read_mesh_npz(tmp_path / "n.npz")
    np.testing.assert_array_equal(np.asarray(back["vertices"], np.float32), v)
    assert "uv" not in back
    with pytest.raises(InputError, match="out of range"):
        spec.write_mesh_npz(tmp_path / "x.npz", v, f + 100)
    assert not (tmp_path / "x.npz").exists()
    np.savez(tmp_path / "bad.npz", vertices=v[:, :2], faces=f)
    with pytest.raises(ValueError, match="vertices must be"):
        spec.read_mesh_npz(tmp_path / "bad.npz")


def test_example_meshes_watertight_and_cameras_see_the_wrist(example):
    import trimesh

    s, path = example
    for rel in spec.mesh_paths(s).values():
        z = np.load(path.parent / rel)
        m = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
        assert m.is_watertight and m.volume > 0
    wrist = np.asarray(s["hand"]["wTh"])[:3, 3]
    for cam in s["cameras"]:
        K, cTw = np.asarray(cam["K"]), np.asarray(cam["cTw"])
        p = cTw[:3, :3] @ wrist + cTw[:3, 3]
        assert p[2] > 0.3
        u, v = (K @ p)[:2] / p[2]
        assert 0 <= u < cam["width"] and 0 <= v < cam["height"]


def test_look_at_is_opencv():
    cTw = np.asarray(spec.look_at_cTw([0.0, -1.0, 0.0], [0.0, 0.0, 0.0]))
    # a point above the target projects above the image centre (smaller v, y down)
    up = cTw @ np.array([0.0, 0.0, 0.1, 1.0])
    right = cTw @ np.array([0.1, 0.0, 0.0, 1.0])
    assert up[1] < 0 and right[0] > 0
    np.testing.assert_allclose((cTw @ [0, 0, 0, 1.0])[:3], [0, 0, 1.0], atol=1e-12)
    K = np.asarray(spec.intrinsics(200, 100, 60.0))
    assert math.isclose(2 * math.degrees(math.atan(100 / K[0, 0])), 60.0)


def test_spec_module_needs_only_the_standard_library(tmp_path):
    code = ("import sys; sys.modules['numpy'] = None\n"
            "from hoi_core.scene import spec\n"
            f"s = spec.example_spec({str(tmp_path / 'x')!r})\n"
            f"assert spec.load({str(tmp_path / 'x' / 'scene.json')!r}, check_meshes=True) == s\n"
            "print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_look_at_straight_down_is_a_valid_rotation():
    cTw = np.asarray(spec.look_at_cTw([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))
    R = cTw[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    np.testing.assert_allclose(R[2], [0, 0, -1], atol=1e-12)


def test_mesh_npz_bytes_are_deterministic_for_lists_and_arrays(tmp_path):
    v, f = spec.icosphere(0.1, 1)
    spec.write_mesh_npz(tmp_path / "a.npz", v, f)
    spec.write_mesh_npz(tmp_path / "b.npz", np.asarray(v, np.float64), np.asarray(f, np.int64))
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    with pytest.raises(InputError, match="NaN"):
        spec.write_mesh_npz(tmp_path / "c.npz", np.full((3, 3), np.nan), [[0, 1, 2]])
    with pytest.raises(InputError, match=r"\(N,3\)"):
        spec.write_mesh_npz(tmp_path / "c.npz", np.zeros((3, 2)), [[0, 1, 2]])


def _poison_hand(d):
    """The field report's input (issue 17, item 9): NaN vertices and a face index out of range."""
    np.savez(d / "hand.npz", vertices=np.full((10, 3), np.nan, np.float32), faces=np.array([[0, 1, 99]], np.int32))


def test_scene_check_reports_nan_vertices_and_out_of_range_faces(example, capsys):
    from hoi_core.cli.main import main as hoi_main

    _s, path = example
    assert hoi_main(["scene", "check", str(path)]) == 0
    capsys.readouterr()
    _poison_hand(path.parent)
    assert hoi_main(["scene", "check", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "hand.mesh" in err and "'hand.npz'" in err, err
    assert "10 of 10 vertices have NaN or infinite coordinates" in err, err
    assert "1 of 1 faces have vertex indices out of range [0, 10) (min 0, max 99)" in err, err
    with pytest.raises(SpecError) as ei:
        spec.load(path, check_meshes=True)
    assert ei.value.field == "hand.mesh"
    with pytest.raises(ValueError, match="NaN"):
        spec.read_mesh_npz(path.parent / "hand.npz")
    assert spec.read_mesh_npz(path.parent / "hand.npz", header_only=True)["faces"] == (1, 3)


def test_mesh_value_problems_are_all_listed_with_and_without_numpy(example):
    _s, path = example
    d = path.parent
    _poison_hand(d)
    v, f = spec.icosphere(0.03, 1)
    uv = np.zeros((len(v), 2), np.float32)
    uv[3] = np.inf
    np.savez(d / "object.npz", vertices=np.asarray(v, np.float32), faces=np.asarray(f, np.int32), uv=uv)
    np.savez(d / "distractor_00.npz", vertices=np.asarray(v, np.float32), faces=np.asarray(f, np.float32))
    with pytest.raises(SpecError) as ei:
        spec.load(path, check_meshes=True)
    msg = str(ei.value)
    assert ei.value.field == "hand.mesh"
    for part in ("hand.mesh: mesh file 'hand.npz'", "object.mesh: mesh file 'object.npz'",
                 "1 of 42 uv rows have NaN or infinite values", "distractors[0].mesh",
                 "faces must be integers, got <f4"):
        assert part in msg, msg
    # the standard-library path (a Blender without numpy) finds the same problems
    code = ("import sys; sys.modules['numpy'] = None\n"
            "from hoi_core.scene import spec\n"
            "for n in ('hand', 'object', 'distractor_00'):\n"
            f"    print(spec.mesh_problems({str(d)!r} + '/' + n + '.npz'))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [str(spec.mesh_problems(d / f"{n}.npz")) for n in ("hand", "object", "distractor_00")]
    assert "max 99" in r.stdout and "uv rows" in r.stdout and "integers" in r.stdout


def test_renderer_mesh_loader_refuses_the_same_meshes(example):
    """render_jobs.build.load_mesh (numpy, what the renderer reads) rejects the poisoned hand too."""
    from render_jobs import build

    _s, path = example
    _poison_hand(path.parent)
    with pytest.raises(build.BuildError, match="NaN"):
        build.load_mesh(str(path.parent / "hand.npz"))
    np.savez(path.parent / "hand.npz", vertices=np.zeros((10, 3), np.float32), faces=np.array([[0, 1, 99]], np.int32))
    with pytest.raises(build.BuildError, match="out of range"):
        build.load_mesh(str(path.parent / "hand.npz"))


def test_spec_codec_and_primitives_are_vendored_with_spec():
    """The npz codec and the stdlib geometry split out of spec.py travel with it into the Blender
    extension (tools/build_extension.py follows spec's imports, lazy ones included)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "tools" / "build_extension.py"
    mod_spec = importlib.util.spec_from_file_location("build_extension_for_test", path)
    tool = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(tool)
    needed, _notes = tool.vendored_modules(["hoi_core.scene.spec"])
    assert {"hoi_core.scene.spec", "hoi_core.scene.npz", "hoi_core.scene.primitives", "hoi_core.atomic"} <= needed
