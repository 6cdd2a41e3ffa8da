"""``--json`` on the commands a script uses (issue 17, "The CLI"): stdout holds exactly one JSON object, the
command's summary with plain keys (numbers as numbers, paths as strings); the human summary line is not on
stdout, and what else the command prints (logs, tables, failures) goes to stderr. Without ``--json`` the
human text is unchanged.

The cheap commands run here; the slow ones (train, grasp, eval ae/multiview/ihoi/views2d, the banks, scene
sample, result texture) assert on their object in the existing test that already runs them.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from hoi_core.cli.main import main


def _json(capsys, argv, rc=0):
    """Run ``hoi ARGV --json``; return (the one object on stdout, stderr)."""
    assert main([*map(str, argv), "--json"]) == rc
    cap = capsys.readouterr()
    lines = cap.out.splitlines()
    assert len(lines) == 1, cap.out           # one line, one object, nothing else
    obj = json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert isinstance(obj, dict)
    return obj, cap.err


def _text(capsys, argv, rc=0) -> str:
    assert main(list(map(str, argv))) == rc
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    """A dataset folder with one frame in the rendered layout (scene.json, world-frame meshes/*.ply,
    annotations.json, views/<vv>/camera.json), made from the example SceneSpec without rendering."""
    from hoi_core.scene import spec as S

    root = tmp_path_factory.mktemp("json-ds")
    fd = root / "frames" / "000000"
    sp = S.example_spec(fd, n_cameras=2, width=64, height=48, n_distractors=0)
    for part in ("hand", "object"):
        m = S.read_mesh_npz(fd / sp[part]["mesh"])
        pose = np.asarray(sp[part]["wTh" if part == "hand" else "wTo"])
        (fd / "meshes").mkdir(exist_ok=True)
        trimesh.Trimesh(np.asarray(m["vertices"]) @ pose[:3, :3].T + pose[:3, 3], m["faces"],
                        process=False).export(fd / "meshes" / f"{part}.ply", encoding="binary")
    (fd / "annotations.json").write_text(json.dumps({"hand": {"wTh": sp["hand"]["wTh"], "side": "right"}}))
    for i, cam in enumerate(sp["cameras"]):
        vd = fd / "views" / f"{i:02d}"
        vd.mkdir(parents=True)
        (vd / "camera.json").write_text(json.dumps({k: cam[k] for k in ("K", "cTw", "width", "height")}))
    return root


def test_hand_export(tmp_path, capsys):
    obj, err = _json(capsys, ["hand", "export", "--pose", "fist", "--out", tmp_path / "h.ply"])
    assert obj == {"mesh": str(tmp_path / "h.ply"), "params": str(tmp_path / "h.json"), "model": "builtin",
                   "side": "right", "pose": "fist", "vertices": 3002, "faces": 6000, "watertight": True}
    assert "wrote" not in err
    meta = json.loads((tmp_path / "h.json").read_text())
    assert (meta["vertices"], meta["faces"]) == (obj["vertices"], obj["faces"])
    assert _text(capsys, ["hand", "export", "--pose", "fist", "--out", tmp_path / "h.ply"]) == \
        f"wrote {tmp_path / 'h.ply'} (3002 vertices, 6000 faces) and {tmp_path / 'h.json'}\n"


def test_scene_check(tmp_path, capsys):
    from hoi_core.scene import spec as S

    S.example_spec(tmp_path / "s", n_cameras=3, n_distractors=2)
    path = tmp_path / "s" / "scene.json"
    obj, _ = _json(capsys, ["scene", "check", path])
    assert obj == {"scene": str(path), "valid": True, "version": S.VERSION, "cameras": 3, "distractors": 2}
    assert _text(capsys, ["scene", "check", path]) == \
        f"{path}: valid SceneSpec v{S.VERSION} (3 cameras, 2 distractors)\n"
    (tmp_path / "s" / "object.npz").write_bytes(b"broken")      # an invalid scene: exit 2, nothing on stdout
    assert main(["scene", "check", str(path), "--json"]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err.startswith("error: ")


def test_result_from_frame_and_check(frame, tmp_path, capsys):
    out = tmp_path / "r"
    obj, _ = _json(capsys, ["result", "from-frame", frame / "frames" / "000000", "--out", out])
    assert obj["out"] == str(out) and obj["views"] == 2 and obj["id"] == "example"
    assert obj["hand_vertices"] > 0 and obj["object_vertices"] > 0
    obj2, _ = _json(capsys, ["result", "check", out])
    assert obj2 == {"result_dir": str(out), "valid": True, "id": "example", "parts": ["hand", "object"],
                    "views": 2, "per_view": 0}
    assert _text(capsys, ["result", "check", out]) == f"ok: {out} (id example; hand, object; 2 views; " \
                                                       "0 per-view reconstructions)\n"


def test_objects_list_sample_repair(tmp_path, capsys):
    from hoi_core.objects import CATEGORIES

    obj, _ = _json(capsys, ["objects", "list"])
    rows = obj["categories"]
    assert [r["category"] for r in rows] == list(CATEGORIES)
    bottle = rows[CATEGORIES.index("bottle")]
    assert bottle["split"] == "obman" and all(isinstance(x, float) for x in bottle["longest_side_cm"])
    assert bottle["longest_side_cm"][0] < bottle["longest_side_cm"][1]
    text = _text(capsys, ["objects", "list"]).splitlines()
    assert text[0].startswith("category") and len(text) == len(CATEGORIES) + 1
    obj, _ = _json(capsys, ["objects", "sample", "--category", "bottle", "--n", "1", "--out", tmp_path / "o"])
    assert obj["n"] == 1 and obj["out"] == str(tmp_path / "o") and obj["manifest"] == str(tmp_path / "o" / "manifest.json")
    o = obj["objects"][0]
    assert o["category"] == "bottle" and (tmp_path / "o" / o["ply"]).is_file() and (tmp_path / "o" / o["npz"]).is_file()
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["objects"][0]["id"] == o["id"]
    obj, _ = _json(capsys, ["objects", "repair", tmp_path / "o" / o["ply"], "--out", tmp_path / "r.ply"])
    assert obj["written"] == [str(tmp_path / "r.ply")] and obj["faces"] > 0 and len(obj["extent_m"]) == 3
    assert isinstance(obj["repair"], list)


def test_eval_meshes_pair(tmp_path, capsys):
    a = trimesh.creation.icosphere(3, radius=0.05)
    b = trimesh.creation.icosphere(3, radius=0.053)
    for name, m in (("gt.npz", a), ("pred.npz", b)):
        np.savez(tmp_path / name, vertices=np.asarray(m.vertices, np.float32), faces=np.asarray(m.faces, np.int32))
    args = ["eval", "meshes", "--pred", tmp_path / "pred.npz", "--gt", tmp_path / "gt.npz", "--part", "object",
            "--align", "hand-frame", "--samples", "2000"]
    obj, err = _json(capsys, args)                      # without --out: the object, not the indented JSON text
    assert obj["mode"] == "pair" and obj["out"] is None and obj["csv"] is None and obj["failures"] == []
    assert 0.1 < obj["chamfer_cm2"] < 0.5 and set(obj["fscore"]) == {"5mm", "10mm"}
    assert err == ""
    obj2, _ = _json(capsys, [*args, "--out", tmp_path / "r.json"])
    assert obj2["out"] == str(tmp_path / "r.json")
    written = json.loads((tmp_path / "r.json").read_text())
    assert {k: obj2[k] for k in written} == written       # the file's figures, nothing rounded
    assert json.loads(_text(capsys, args)) == {k: v for k, v in obj.items() if k not in ("out", "csv")}


def test_dataset_sdf_and_samples(frame, capsys):
    obj, err = _json(capsys, ["dataset", "sdf", frame, "--res", "32"])
    assert obj == {"out": str(frame), "file": "sdf_32.npz", "written": 1, "skipped": 0, "failed": 0, "frames": 1,
                   "failures": []}
    assert (frame / "frames" / "000000" / "sdf_32.npz").is_file()
    assert _text(capsys, ["dataset", "sdf", frame, "--res", "32"]) == \
        "sdf_32: 0 written, 1 already done, 0 failed (of 1 frames)\n"
    obj, _ = _json(capsys, ["dataset", "sdf-samples", frame, "--n", "500"])
    assert obj["written"] == 1 and obj["file"] == "sdf_samples_500.npz" and obj["failed"] == 0


def test_dataset_sdf_counts_a_failed_frame(frame, tmp_path, capsys):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(frame, root, ignore=shutil.ignore_patterns("sdf_*.npz"))
    shutil.copytree(root / "frames" / "000000", root / "frames" / "000001")
    (root / "frames" / "000001" / "annotations.json").write_text("{broken")
    (root / "frames" / "000001" / "scene.json").write_text("{broken")
    obj, err = _json(capsys, ["dataset", "sdf", root, "--res", "32"], rc=1)
    assert (obj["written"], obj["failed"], obj["frames"]) == (1, 1, 2) and obj["failures"][0]["id"] == "000001"
    assert "failed 000001" in err


def test_doctor(capsys):
    rc = main(["doctor", "--no-render", "--json"])
    cap = capsys.readouterr()
    obj = json.loads(cap.out)
    names = [c["name"] for c in obj["checks"]]
    assert {"numpy", "torch", "bpy", "trimesh", "EXR round trip"} <= set(names) and "bpy render" not in names
    assert all(isinstance(c["ok"], bool) and isinstance(c["message"], str) for c in obj["checks"])
    assert obj["problems"] == sum(not c["ok"] for c in obj["checks"]) and obj["ok"] == (obj["problems"] == 0)
    assert rc == (0 if obj["ok"] else 1)
    assert "EXR round trip" in cap.err                  # the table, for a person, on stderr


def test_doctor_reports_broken_module(monkeypatch, capsys):
    from hoi_core.cli import doctor

    real = doctor.importlib.import_module

    def broken(name, *a, **k):
        if name == "trimesh":
            raise ImportError("No module named 'trimesh'")
        return real(name, *a, **k)

    monkeypatch.setattr(doctor.importlib, "import_module", broken)
    assert main(["doctor", "--no-render", "--json"]) == 1
    obj = json.loads(capsys.readouterr().out)
    row = next(c for c in obj["checks"] if c["name"] == "trimesh")
    assert obj["ok"] is False and obj["problems"] >= 1 and row["ok"] is False and "make venv" in row["message"]


def test_every_command_takes_json():
    """The issue's list, kept true: a new command without ``--json`` fails here."""
    import argparse

    from hoi_core.cli.main import build_parser

    def leaves(parser, name):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield name, {o for a in parser._actions for o in a.option_strings}
            return
        for n, sp in subs[0].choices.items():
            yield from leaves(sp, f"{name} {n}".strip())

    commands = dict(leaves(build_parser(), ""))
    assert len(commands) > 30 and "train ghop" in commands and "eval views2d" in commands
    assert sorted(n for n, opts in commands.items() if "--json" not in opts) == []
