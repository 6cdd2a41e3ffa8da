"""Scene composition and planning with the real hand model, objects and grasp synthesis (fast
settings): determinism across shards and reruns, resume, failure counting, CLI.

Grasp synthesis dominates the cost (seconds per frame), so the tests share one planned job and
compose only 4 frames in all."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from hoi_core.cli.main import main as hoi_main
from hoi_core.scene import spec
from hoi_core.scene.plan import parse_shard, plan_job, read_plan, shard_frames

JOB = """
[job]
name = "t"
frames = 2
seed = 11

[render]
width = 64
height = 48
samples = 4
denoise = false

[scene]
views = 3
clutter = [1, 2]
held_prob = 0.5

[objects]
categories = ["can", "box"]
distractors = ["can", "box", "ball"]

[splits]
train = 0.5
val = 0.0
test = 0.5
test_categories = ["box"]

[grasp]
fast = true
candidates = 2
attempts = 2
"""


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    root = tmp_path_factory.mktemp("plan")
    job = root / "job.toml"
    job.write_text(JOB)
    rep = plan_job(job, root / "a")
    return root, job, rep


def _world(spec_dict, base, which):
    part = spec_dict[which]
    z = np.load(os.path.join(base, part["mesh"]))
    T = np.asarray(part["wTh" if which == "hand" else "wTo"])
    return z["vertices"].astype(np.float64) @ T[:3, :3].T + T[:3, 3], z["faces"]


def test_plan_layout_and_contents(planned):
    root, job, rep = planned
    out = root / "a"
    assert not rep.failed, rep.failed
    assert sorted(rep.planned) == ["000000", "000001"]
    assert (out / "job.toml").read_bytes() == job.read_bytes()
    doc = read_plan(str(out))
    assert doc["format"] == "hoi-plan" and doc["version"] == 1 and doc["n_frames"] == 2
    assert [f["id"] for f in doc["frames"]] == ["000000", "000001"]
    assert [f["index"] for f in doc["frames"]] == [0, 1]
    for fr in doc["frames"]:
        path = out / fr["scene"]
        s = spec.load(path, check_meshes=True)
        assert s["id"] == fr["id"] and s["meta"]["split"] == fr["split"]
        assert len(s["cameras"]) == 3 and s["cameras"][0]["width"] == 64 and s["render"]["samples"] == 4
        # unseen-category split: test frames use the held-out category only
        assert (s["object"]["category"] == "box") == (fr["split"] == "test")
        assert 1 <= len(s["distractors"]) + s["meta"]["clutter_unplaced"] <= 2
        for m in [s["object"]["material"], s["table"]["material"]] + [d["material"] for d in s["distractors"]]:
            t = m["texture"]
            if t and t["kind"] == "image":
                assert (out / "textures" / (t["image"].split(":")[1] + ".png")).is_file()
        base = path.parent
        hand_w, hf = _world(s, base, "hand")
        obj_w, of = _world(s, base, "object")
        # above the table (resting objects touch it)
        assert obj_w[:, 2].min() > -1e-4 and hand_w[:, 2].min() > -1e-4
        if s["meta"]["placement"] == "resting":
            assert abs(obj_w[:, 2].min()) < 1e-4
        # the hand holds the object: close to its surface
        obj_m = trimesh.Trimesh(obj_w, of, process=False)
        _, dist, _ = trimesh.proximity.closest_point(obj_m, hand_w[::7])
        assert dist.min() < 0.01
        # joints_h: the wrist keypoint is the origin of the hand frame
        assert np.linalg.norm(np.asarray(s["hand"]["joints_h"][0])) < 1e-5
        # world hand parameters reproduce the world mesh
        import torch

        from hoi_core.hand import HandModel

        model = HandModel.builtin(s["hand"]["side"])
        params = {k: torch.tensor(s["hand"][k], dtype=torch.float32)[None]
                  for k in ("global_orient", "hand_pose", "betas", "transl")}
        with torch.no_grad():
            v = model(**params).vertices[0].double().numpy()
        assert np.abs(v - hand_w).max() < 2e-4
        # distractors stand on the table and do not overlap the hand-object pair
        for i, d in enumerate(s["distractors"]):
            z = np.load(base / d["mesh"])
            T = np.asarray(d["wTo"])
            dv = z["vertices"].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            assert abs(dv[:, 2].min()) < 1e-4
            dm = trimesh.Trimesh(dv, z["faces"], process=False)
            _, dd, _ = trimesh.proximity.closest_point(dm, np.concatenate([hand_w[::5], obj_w[::5]]))
            assert dd.min() > 0.01
        # cameras see the wrist
        wrist = np.asarray(s["hand"]["wTh"])[:3, 3]
        for cam in s["cameras"]:
            cTw = np.asarray(cam["cTw"])
            p = cTw[:3, :3] @ wrist + cTw[:3, 3]
            u, v_ = (np.asarray(cam["K"]) @ p)[:2] / p[2]
            assert 0.5 <= np.linalg.norm(p) <= 1.2 + 1e-6
            assert 0 <= u < 64 and 0 <= v_ < 48


@pytest.mark.slow
def test_shards_resume_and_reruns_reproduce_frames_exactly(planned):
    root, job, _ = planned
    b = root / "b"
    (b / "plan" / "000001").mkdir(parents=True)  # a broken frame folder (no scene.json)
    (b / "plan" / "000001" / "hand.npz").write_bytes(b"junk")
    (b / "plan" / ".000001.tmp-leftover").mkdir()  # a killed run's temporary folder
    r1 = plan_job(job, b, shard="1/2")
    assert r1.planned == ["000001"] and r1.skipped == [] and not r1.failed
    assert not (b / "plan" / ".000001.tmp-leftover").exists()
    pa, pb = root / "a" / "plan" / "000001", b / "plan" / "000001"
    assert sorted(os.listdir(pa)) == sorted(os.listdir(pb))
    for name in os.listdir(pa):  # byte-identical scene.json and meshes
        assert (pa / name).read_bytes() == (pb / name).read_bytes(), name
    # resume: frame 0 already planned (copied), frame 1 planned above -> nothing to do
    shutil.copytree(root / "a" / "plan" / "000000", b / "plan" / "000000")
    r = plan_job(job, b)
    assert r.planned == [] and sorted(r.skipped) == ["000000", "000001"]
    assert "planned 0, already planned 2, failed 0 of 2" in r.summary()
    assert read_plan(str(b))["frames"] == read_plan(str(root / "a"))["frames"]


def test_a_different_job_is_refused_in_the_same_folder(planned, tmp_path):
    root, job, _ = planned
    other = tmp_path / "other.toml"
    other.write_text(JOB.replace("seed = 11", "seed = 12"))
    from hoi_core.errors import InputError

    with pytest.raises(InputError, match="different job"):
        plan_job(other, root / "a")


def test_failures_are_logged_and_counted_without_stopping(tmp_path):
    (tmp_path / "broken.obj").write_text("this is not a mesh\n")
    job = tmp_path / "job.toml"
    job.write_text(JOB.replace('categories = ["can", "box"]', 'categories = []\nmeshes = ["broken.obj"]')
                   .replace('test_categories = ["box"]', "").replace("attempts = 2", "attempts = 1"))
    rep = plan_job(job, tmp_path / "out")
    assert len(rep.failed) == 2 and not rep.planned
    assert all("broken.obj" in err for _, err in rep.failed), rep.failed
    lines = (tmp_path / "out" / "plan_failures.jsonl").read_text().splitlines()
    assert [json.loads(x)["id"] for x in lines] == ["000000", "000001"]
    assert read_plan(str(tmp_path / "out"))["frames"] == []
    assert not [n for n in os.listdir(tmp_path / "out" / "plan") if n.startswith(".")]
    r = subprocess.run([sys.executable, "-m", "hoi_core", "plan", str(job), "--out", str(tmp_path / "out"),
                        "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 1 and "failed 2 of 2" in r.stdout, r.stdout + r.stderr


def test_shard_parsing():
    assert parse_shard("1/4") == (1, 4) and parse_shard(None) is None
    assert shard_frames(7, (1, 3)) == [1, 4]
    from hoi_core.errors import InputError

    for bad in ("4/4", "1", "a/b", "-1/2", "0/0"):
        with pytest.raises(InputError, match="--shard"):
            parse_shard(bad)


@pytest.mark.slow
def test_scene_sample_cli(tmp_path, capsys):
    out = tmp_path / "s" / "scene.json"
    rc = hoi_main(["scene", "sample", "--seed", "5", "--cameras", "2", "--clutter", "1", "--width", "64",
                   "--height", "64", "--category", "can", "--out", str(out), "--json"])
    assert rc == 0
    s = spec.load(out, check_meshes=True)
    assert s["seed"] == 5 and len(s["cameras"]) == 2 and s["object"]["category"] == "can"
    assert len(s["distractors"]) + s["meta"]["clutter_unplaced"] == 1
    # --json (issue 17): one object on stdout, what the human line says
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 1 and json.loads(printed[0]) == {
        "out": str(out), "seed": 5, "category": "can", "object": s["object"]["id"], "side": s["hand"]["side"],
        "placement": s["meta"]["placement"], "distractors": len(s["distractors"]), "cameras": 2}
    assert hoi_main(["scene", "check", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: valid SceneSpec")
    # bad arguments: one clear line, exit 2, nothing written
    bad = tmp_path / "bad" / "scene.json"
    r = subprocess.run([sys.executable, "-m", "hoi_core", "scene", "sample", "--clutter", "3..1",
                        "--out", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: --clutter") and "Traceback" not in r.stderr
    assert not bad.parent.exists()


def test_plan_cli_bad_job(tmp_path):
    job = tmp_path / "j.toml"
    job.write_text("[job]\nframes = 1\nseed = 1\n[scene]\nrig = \"kinect\"\n")
    r = subprocess.run([sys.executable, "-m", "hoi_core", "plan", str(job), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "[scene].rig" in r.stderr and str(job) in r.stderr
    assert not (tmp_path / "o").exists()
