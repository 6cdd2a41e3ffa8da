"""`hoi plan` refuses a job whose mesh is in the wrong unit, and sizes beyond their upper bounds,
before planning anything (field report, issue 17 items 2 and 12): exit 2, one line naming the file,
the key and what is allowed, no output folder."""
from __future__ import annotations

import time

import pytest

from hoi_core.cli.main import main

JOB = """
[job]
name = "bounds"
frames = {frames}
seed = 6

[render]
width = 64
height = 64
samples = 2

[scene]
views = 2
clutter = {clutter}

[objects]
categories = {categories}
meshes = {meshes}
mesh_units = "m"

[grasp]
candidates = {candidates}
"""


def _job(tmp_path, frames=6, clutter=0, categories='["can"]', meshes="[]", candidates=2):
    p = tmp_path / "job.toml"
    p.write_text(JOB.format(frames=frames, clutter=clutter, categories=categories, meshes=meshes,
                            candidates=candidates))
    return p


def _plan(job, out, capsys):
    t0 = time.perf_counter()
    rc = main(["plan", str(job), "--out", str(out), "--limit", "1", "--no-progress"])
    err = capsys.readouterr().err
    return rc, err, time.perf_counter() - t0


def test_plan_refuses_a_mesh_in_the_wrong_unit(tmp_path, capsys):
    import trimesh

    trimesh.creation.box(extents=(1e6, 1e6, 1e6)).export(tmp_path / "giant.obj")
    job = _job(tmp_path, categories="[]", meshes='["giant.obj"]')
    rc, err, _ = _plan(job, tmp_path / "d2", capsys)
    assert rc == 2, err
    assert f"{job}: [objects].meshes: 'giant.obj' with mesh_units = 'm': object is 1e+06 m long" in err, err
    assert "a hand grasps objects of 1 cm to 1 m" in err and "Traceback" not in err
    assert not (tmp_path / "d2").exists()


@pytest.mark.parametrize("kw, expect", [
    ({"clutter": 100000}, "[scene].clutter: at most 32 distractors per frame (allowed range [0, 32])"),
    ({"frames": 2000000000}, "[job].frames: must lie in [1, 1000000], got 2000000000"),
    ({"candidates": 1000000000}, "[grasp].candidates: must lie in [1, 64], got 1000000000"),
])
def test_plan_refuses_sizes_beyond_their_bounds_at_once(tmp_path, capsys, kw, expect):
    job = _job(tmp_path, **kw)
    rc, err, dt = _plan(job, tmp_path / "d12", capsys)
    assert rc == 2 and expect in err and "Traceback" not in err, err
    assert dt < 30 and not (tmp_path / "d12").exists()


def test_scene_sample_refuses_huge_clutter(tmp_path, capsys):
    rc = main(["scene", "sample", "--clutter", "0..100000", "--out", str(tmp_path / "s" / "scene.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "--clutter: at most 32 distractors per frame" in err, err
    assert not (tmp_path / "s").exists()
