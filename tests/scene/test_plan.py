"""Scene composition and planning with the real hand model, objects and grasp synthesis (fast
settings): determinism across shards and reruns, resume, failure counting, CLI."""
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
frames = 3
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
candidates = 1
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
    assert sorted(rep.planned) == ["000000", "000001", "000002"]
    assert (out / "job.toml").read_bytes() == job.read_bytes()
    doc = read_plan(str(out))
    assert doc["format"] == "hoi-plan" and doc["version"] == 1 and doc["n_frames"] == 3
    assert [f["id"] for f in doc["frames"]] == ["000000", "000001", "000002"]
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


def test_shards_and_reruns_reproduce_frames_exactly(planned):
    root, job, _ = planned
    b = root / "b"
    r1 = plan_job(job, b, shard="1/2")
    assert r1.planned == ["000001"]
    r0 = plan_job(job, b, shard=(0, 2))
    assert r0.planned == ["000000", "000002"]
    for fid in ("000000", "000001", "000002"):
        pa, pb = root / "a" / "plan" / fid, b / "plan" / fid
        assert (pa / "scene.json").read_bytes() == (pb / "scene.json").read_bytes()
        assert sorted(os.listdir(pa)) == sorted(os.listdir(pb))
        for name in os.listdir(pa):
            assert (pa / name).read_bytes() == (pb / name).read_bytes(), name
    assert read_plan(str(b))["frames"] == read_plan(str(root / "a"))["frames"]


def test_resume_skips_planned_frames_and_replans_broken_ones(planned):
    root, job, _ = planned
    c = root / "c"
    shutil.copytree(root / "a", c)
    ref = (c / "plan" / "000001" / "scene.json").read_bytes()
    os.remove(c / "plan" / "000001" / "object.npz")  # broken frame
    (c / "plan" / ".000002.tmp-leftover").mkdir()  # a killed run's temporary folder
    rep = plan_job(job, c)
    assert rep.planned == ["000001"] and sorted(rep.skipped) == ["000000", "000002"]
    assert (c / "plan" / "000001" / "scene.json").read_bytes() == ref
    assert not (c / "plan" / ".000002.tmp-leftover").exists()
    assert "planned 1, already planned 2, failed 0 of 3" in rep.summary()


def test_a_different_job_is_refused_in_the_same_folder(planned, tmp_path):
    root, job, _ = planned
    other = tmp_path / "other.toml"
    other.write_text(JOB.replace("seed = 11", "seed = 12"))
    from hoi_core.errors import InputError

    with pytest.raises(InputError, match="different job"):
        plan_job(other, root / "a")


def test_failures_are_logged_and_counted_without_stopping(tmp_path):
    # a mesh file that loads but cannot be grasped: a 2 m box (too large for any hand)
    big = trimesh.creation.box((2.0, 2.0, 2.0))
    big.export(tmp_path / "huge.ply")
    job = tmp_path / "job.toml"
    job.write_text(JOB.replace('categories = ["can", "box"]', 'categories = []\nmeshes = ["huge.ply"]')
                   .replace('test_categories = ["box"]', "").replace("frames = 3", "frames = 2")
                   .replace("attempts = 2", "attempts = 1"))
    rep = plan_job(job, tmp_path / "out")
    assert len(rep.failed) == 2 and not rep.planned
    lines = (tmp_path / "out" / "plan_failures.jsonl").read_text().splitlines()
    assert [json.loads(x)["id"] for x in lines] == ["000000", "000001"]
    assert read_plan(str(tmp_path / "out"))["frames"] == []
    assert not [n for n in os.listdir(tmp_path / "out" / "plan") if n.startswith(".")]


def test_shard_parsing():
    assert parse_shard("1/4") == (1, 4) and parse_shard(None) is None
    assert shard_frames(7, (1, 3)) == [1, 4]
    from hoi_core.errors import InputError

    for bad in ("4/4", "1", "a/b", "-1/2", "0/0"):
        with pytest.raises(InputError, match="--shard"):
            parse_shard(bad)


def test_scene_sample_cli(tmp_path, capsys):
    out = tmp_path / "s" / "scene.json"
    rc = hoi_main(["scene", "sample", "--seed", "5", "--views", "2", "--clutter", "0..1", "--width", "64",
                   "--height", "64", "--category", "can", "--out", str(out)])
    assert rc == 0
    s = spec.load(out, check_meshes=True)
    assert s["seed"] == 5 and len(s["cameras"]) == 2 and s["object"]["category"] == "can"
    assert "wrote" in capsys.readouterr().out
    assert hoi_main(["scene", "check", str(out)]) == 0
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
