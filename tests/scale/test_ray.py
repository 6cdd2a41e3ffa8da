"""Ray planning and rendering on a real local Ray cluster (no mock): byte-identical to a local run,
resume after a killed driver and a killed worker, plan-only, joining a running cluster by address,
clear errors; and ``hoi dataset merge`` of per-node copies.

The job is tiny (3 frames, 2 views of 48x32, 2 samples, one object with a 2-grasp library) so each
Ray run takes seconds; the grasp library is shared through --grasp-cache (a warm library gives the
same plan as a cold one: tests/scene/test_grasp_library.py)."""
from __future__ import annotations

import filecmp
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

import ray

from hoi_core.data.merge import MergeError, merge_datasets

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(autouse=True)
def _one_ray_cluster_at_a_time():
    """The Ray tests of parallel pytest-xdist workers take turns (a file lock): each starts its own
    cluster on the shared cores (pytest-xdist's xdist_group marker does not group here: measured)."""
    import tempfile

    from filelock import FileLock

    with FileLock(os.path.join(tempfile.gettempdir(), "hoi-tests-ray.lock")):
        yield

JOB = """
[job]
name = "raytest"
frames = 3
seed = 7

[render]
width = 48
height = 32
samples = 2
denoise = false

[scene]
views = 2
clutter = [0, 1]

[objects]
categories = ["can"]
distractors = ["box"]
pool = 1

[splits]
train = 1.0
val = 0.0
test = 0.0

[grasp]
fast = true
library_size = 2
attempts = 1
"""
IDS = ["000000", "000001", "000002"]


def _hoi(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "hoi_core", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, **kw)


def _files(root, subs=("frames", "plan")):
    out = {}
    for sub in subs:
        for d, _dirs, names in os.walk(os.path.join(root, sub)):
            for n in names:
                p = os.path.join(d, n)
                out[os.path.relpath(p, root)] = p
    return out


def _same(a, b, subs=("frames", "plan")):
    fa, fb = _files(a, subs), _files(b, subs)
    assert sorted(fa) == sorted(fb)
    diff = [k for k in fa if not filecmp.cmp(fa[k], fb[k], shallow=False)]
    assert diff == [], diff[:5]
    assert filecmp.cmp(os.path.join(a, "plan.json"), os.path.join(b, "plan.json"), shallow=False)


def _index_ids(root):
    with open(os.path.join(root, "index.jsonl")) as f:
        return [json.loads(line)["id"] for line in f if line.strip()]


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A local `hoi render` of the job (the reference), and its warm grasp library."""
    root = tmp_path_factory.mktemp("ray")
    (root / "job.toml").write_text(JOB)
    r = _hoi("render", root / "job.toml", "--out", root / "local", "--grasp-cache", root / "grasps",
             "--no-progress", "--threads", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(_index_ids(root / "local")) == IDS
    return root


def _ray_render(ref, out, *extra, **kw):
    return [sys.executable, "-m", "hoi_core", "render", str(ref / "job.toml"), "--out", str(out),
            "--grasp-cache", str(ref / "grasps"), "--no-progress", "--ray", "local", "--ray-cpus", "2", *extra]


def test_ray_render_is_byte_identical_to_a_local_run(ref, tmp_path):
    from hoi_core import progress

    r = subprocess.run(_ray_render(ref, tmp_path / "d"), cwd=REPO, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "HOI_PROGRESS": "json"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "planned 3 (already 0), rendered 3" in r.stderr, r.stderr[-3000:]
    recs = [x for x in map(progress.parse, r.stderr.splitlines()) if x and x["stage"] == "ray"]
    assert [x["done"] for x in recs] == [0, 1, 2, 3] and recs[-1]["rendered"] == 3 and recs[-1]["total"] == 3, \
        r.stderr[-3000:]
    _same(ref / "local", tmp_path / "d")
    ids = _index_ids(tmp_path / "d")
    assert sorted(ids) == IDS and len(ids) == 3
    # a rerun finds everything complete and starts no cluster
    r = subprocess.run(_ray_render(ref, tmp_path / "d"), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "planned 0 (already 3), rendered 0 (already 3" in r.stderr, r.stderr[-2000:]
    assert len(_index_ids(tmp_path / "d")) == 3


def test_ray_plan_only_then_a_local_render_gives_the_same_dataset(ref, tmp_path):
    out = tmp_path / "p"
    r = _hoi("plan", ref / "job.toml", "--out", out, "--grasp-cache", ref / "grasps", "--no-progress",
             "--ray", "local", "--ray-cpus", "2", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert doc["planned"] == 3 and doc["rendered"] == 0 and doc["failed"] == [] and doc["cluster_cpus"] == 2
    assert not os.path.exists(out / "frames")
    _same(ref / "local", out, subs=("plan",))
    r = subprocess.run([sys.executable, "-m", "render_jobs", str(out), "--no-progress", "--threads", "1"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    _same(ref / "local", out)


def _wait_for(cond, timeout, what):
    t = time.time() + timeout
    while time.time() < t:
        v = cond()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _procs():
    """(pid, ppid, cmdline) of this machine's processes (Linux /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        out.append((int(d), ppid, cmd))
    return out


def test_killed_driver_then_rerun_completes_without_duplicates(ref, tmp_path):
    out = tmp_path / "k"
    p = subprocess.Popen(_ray_render(ref, out), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        _wait_for(lambda: os.path.exists(out / "index.jsonl") and os.path.getsize(out / "index.jsonl") > 0,
                  240, "a first rendered frame")
    finally:
        os.killpg(p.pid, signal.SIGKILL)   # the driver and the local cluster it started
        p.wait()
    done = _index_ids(out)
    assert 1 <= len(done) <= 3
    for fid in done:
        assert os.path.isdir(out / "frames" / fid)
    r = subprocess.run(_ray_render(ref, out), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    import re
    m = re.search(r"planned (\d+) \(already (\d+)\), rendered (\d+) \(already (\d+)", r.stderr)
    assert m and int(m[1]) + int(m[2]) == 3 and int(m[3]) + int(m[4]) == 3, r.stderr[-2000:]
    assert int(m[4]) >= len(done)
    ids = _index_ids(out)
    assert sorted(ids) == IDS and len(ids) == 3
    assert not [d for d in os.listdir(out / "frames") if d.startswith(".")]
    assert not [d for d in os.listdir(out / "plan") if d.startswith(".")]
    _same(ref / "local", out)


def test_killed_worker_task_is_retried_by_ray(ref, tmp_path):
    out = tmp_path / "w"
    p = subprocess.Popen(_ray_render(ref, out, "--max-retries", "2"), cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        def rendering_worker():
            ps = _procs()
            parent = {pid: pp for pid, pp, _c in ps}

            def ours(pid):   # a descendant of this test's driver (never another run's worker)
                seen = set()
                while pid in parent and pid not in seen:
                    if pid == p.pid:
                        return True
                    seen.add(pid)
                    pid = parent[pid]
                return False

            workers = {pid for pid, _pp, cmd in ps if cmd.startswith("ray::hoi-frame") and ours(pid)}
            kids = [(pp, pid) for pid, pp, cmd in ps if pp in workers and "render_jobs" in cmd]
            return kids[0] if kids else None

        worker, child = _wait_for(rendering_worker, 240, "a worker rendering a frame")
        os.kill(worker, signal.SIGKILL)
        # the render child dies with its worker (PR_SET_PDEATHSIG): no orphan writes the frame
        _wait_for(lambda: not any(pid == child for pid, _pp, _c in _procs()), 30, "the render child to exit")
        so, se = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 0, se[-3000:]
    ids = _index_ids(out)
    assert sorted(ids) == IDS and len(ids) == 3
    _same(ref / "local", out)


def test_joins_a_running_cluster_by_address(ref, tmp_path):
    ctx = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        addr = ctx.address_info["gcs_address"]
        r = _hoi("plan", ref / "job.toml", "--out", tmp_path / "a", "--grasp-cache", ref / "grasps",
                 "--no-progress", "--ray", addr)
        assert r.returncode == 0, r.stderr[-3000:]
        assert f"ray {addr} (2 CPUs): planned 3" in r.stderr
        _same(ref / "local", tmp_path / "a", subs=("plan",))
    finally:
        ray.shutdown()


@pytest.mark.parametrize("args,msg", [
    (["--ray", "127.0.0.1:1"], "--ray 127.0.0.1:1: no Ray head answers there"),
    (["--ray", "nonsense"], "expected local, auto, HOST:PORT"),
    (["--ray", "127.0.0.1:1", "--ray-cpus", "2"], "--ray 127.0.0.1:1: no Ray head"),
    (["--ray-cpus", "2"], "--ray-cpus"),
    (["--ray", "local", "--threads", "2"], "--threads: with --ray"),
    (["--cpus-per-task", "2"], "only with --ray"),
    (["--ray", "local", "--ray-cpus", "2", "--cpus-per-task", "3"], "no node of the cluster has 3 CPU(s)"),
    (["--ray", "local", "--gpus-per-task", "1.5"], "above 1, a whole number"),
])
def test_bad_ray_arguments_fail_clearly_and_write_nothing(ref, tmp_path, args, msg):
    out = tmp_path / "bad"
    r = _hoi("render", ref / "job.toml", "--out", out, "--no-progress", *args, timeout=60)
    assert r.returncode == 2 and msg in r.stderr, r.stderr[-2000:]
    assert not out.exists()


def test_plan_limit_is_refused_with_ray(ref, tmp_path):
    r = _hoi("plan", ref / "job.toml", "--out", tmp_path / "l", "--ray", "local", "--limit", "1", timeout=60)
    assert r.returncode == 2 and "--limit is for local runs" in r.stderr


# ------------------------------------------------------------------ hoi dataset merge (per-node output)
@pytest.fixture(scope="module")
def shards(ref, tmp_path_factory):
    """The job rendered as two shards into two folders (as two nodes without a shared file system would)."""
    root = tmp_path_factory.mktemp("shards")
    for i in (0, 1):
        r = _hoi("render", ref / "job.toml", "--out", root / f"s{i}", "--shard", f"{i}/2", "--grasp-cache",
                 ref / "grasps", "--no-progress", "--threads", "1", "--json")
        assert r.returncode == 0, r.stderr[-3000:]
        doc = json.loads(r.stdout)   # --json: the plan's and the renderer's summaries in one object
        n = 2 if i == 0 else 1
        assert doc["plan"]["planned"] == n and doc["render"] == {"rendered": n, "failed": 0, "skipped": 0, "total": n}
    return root


def test_merge_of_per_node_copies_equals_one_run(ref, shards, tmp_path):
    out = tmp_path / "m"
    r = _hoi("dataset", "merge", shards / "s0", shards / "s1", "--out", out, "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert sorted(doc["frames_added"]) == IDS and doc["rendered"] == 3 and doc["job_frames"] == 3
    _same(ref / "local", out)
    assert sorted(_index_ids(out)) == IDS
    assert _hoi("dataset", "check", out).returncode == 0
    # merging again (or a source twice) adds nothing and duplicates no index line
    rep = merge_datasets([shards / "s0", shards / "s1", shards / "s0"], out)
    assert rep.frames_added == [] and sorted(rep.frames_present) == IDS
    assert len(_index_ids(out)) == 3


def test_merge_resumes_after_a_stop_between_rename_and_index_line(ref, shards, tmp_path):
    out = tmp_path / "m"
    merge_datasets([shards / "s0"], out)
    lines = open(out / "index.jsonl").read().splitlines()
    with open(out / "index.jsonl", "w") as f:   # as if stopped after the last rename, before its line
        f.write("\n".join(lines[:-1]) + ("\n" if len(lines) > 1 else ""))
    rep = merge_datasets([shards / "s0", shards / "s1"], out)
    assert sorted(_index_ids(out)) == IDS and rep.rendered == 3
    _same(ref / "local", out)


def test_merge_refuses_conflicts_and_other_jobs_before_writing(ref, shards, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(shards / "s0", bad)
    fid = _index_ids(bad)[0]
    rgb = bad / "frames" / fid / "views" / "00" / "rgb.png"
    rgb.write_bytes(rgb.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(MergeError, match=f"frame {fid}: .* differ; nothing was merged"):
        merge_datasets([shards / "s0", shards / "s1", bad], tmp_path / "m")
    assert not (tmp_path / "m" / "frames").exists()
    other = tmp_path / "other"
    shutil.copytree(shards / "s1", other)
    (other / "job.toml").write_text(JOB.replace("seed = 7", "seed = 8"))
    r = _hoi("dataset", "merge", shards / "s0", other, "--out", tmp_path / "m2")
    assert r.returncode == 2 and "a different job than" in r.stderr
    r = _hoi("dataset", "merge", shards / "s0", tmp_path / "nope", "--out", tmp_path / "m3")
    assert r.returncode == 2 and "no such folder" in r.stderr
    assert not (tmp_path / "m2").exists() and not (tmp_path / "m3").exists()


def test_a_nodes_own_copy_holds_its_frames_and_the_job_and_merges(ref, tmp_path):
    """Per-node output: what a worker writes into a folder the driver never touched (called here
    without Ray, as a worker calls it) is a job folder of its own that merges into the dataset."""
    from hoi_core.scale.ray_jobs import frame_task
    from hoi_core.scene.job import load_job

    job = load_job(ref / "job.toml")
    toml = (ref / "job.toml").read_bytes()
    for node, frames in (("n1", [0, 2]), ("n2", [1])):
        for i in frames:
            res = frame_task(job, str(tmp_path / node), i, str(ref / "grasps"), True, threads=1, job_toml=toml)
            assert res.get("planned") and res.get("rendered") and not res.get("error"), res
    assert (tmp_path / "n2" / "job.toml").read_bytes() == toml
    rep = merge_datasets([tmp_path / "n1", tmp_path / "n2"], tmp_path / "m")
    assert sorted(rep.frames_added) == IDS
    _same(ref / "local", tmp_path / "m")
