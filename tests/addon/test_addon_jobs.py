"""Background jobs: the process runner (progress, cancel), and the panel's render and
reconstruct operators end to end with real child processes."""
from __future__ import annotations

import json
import os
import sys
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_progress_parsing(addon):
    """Only the toolkit's machine-readable lines are progress (issue 17: it was scraped from free text,
    so a Blender log line 'Sample 3/16' moved the bar)."""
    pp = addon.process.parse_progress
    assert pp('hoi-progress {"done": 3, "failed": 0, "stage": "render", "total": 8}') == pytest.approx(3 / 8)
    assert pp('hoi-progress {"done": 0, "stage": "plan", "total": 0}') is None
    for text in ("render 0/1: 3/8 frames, 2.00 frames/s, ETA 3 s, 0 failed",
                 "Fra:1 Mem:20.1M | Sample 3/16", "decoding 45%", "hoi-progress {broken", "loading checkpoint"):
        assert pp(text) is None, text


def test_background_job_progress_and_output(addon):
    code = ("import os, sys, time\n"
            "from hoi_core import progress\n"
            "assert os.environ['HOI_PROGRESS'] == 'json'\n"
            "sys.stderr.write('\\rFra:1 | Sample 9/10')\n"
            "for i in range(1, 5):\n"
            "    progress.emit('work', i, 4, failed=1); time.sleep(0.05)\n"
            "print('\\nall done')\n")
    job = addon.process.BackgroundJob([sys.executable, "-c", code], pythonpath=REPO)
    assert job.wait(30) == 0
    assert job.progress == pytest.approx(1.0) and job.status == "work 4/4, 1 failed"
    assert list(job.lines)[-1] == "all done"
    assert "Fra:1 | Sample 9/10" in job.lines  # carriage-return updates are split into lines
    assert not any(line.startswith("hoi-progress") for line in job.lines)


def test_toolkit_commands_write_progress_lines(tmp_path):
    """``hoi plan`` with HOI_PROGRESS=json: one line per frame, no tqdm bar."""
    import subprocess

    from hoi_core import progress

    job = tmp_path / "job.toml"
    job.write_text("[job]\nname = 'p'\nframes = 2\nseed = 1\n[render]\nwidth = 32\nheight = 32\n"
                   "[scene]\nviews = 1\nclutter = [0, 0]\n[objects]\ncategories = ['can']\n[grasp]\nfast = true\n"
                   "attempts = 1\n")
    r = subprocess.run([sys.executable, "-m", "hoi_core", "plan", str(job), "--out", str(tmp_path / "o")],
                       cwd=REPO, capture_output=True, text=True, timeout=300, env={**os.environ, "HOI_PROGRESS": "json"})
    assert r.returncode == 0, r.stderr[-2000:]
    recs = [progress.parse(line) for line in r.stderr.splitlines() if progress.parse(line)]
    assert [(x["stage"], x["done"], x["total"]) for x in recs] == [("plan", 0, 2), ("plan", 1, 2), ("plan", 2, 2)]
    assert "frame/s" not in r.stderr and "it/s" not in r.stderr


def test_background_job_cancel_kills_children(addon, tmp_path):
    pid_file = tmp_path / "child.pid"
    code = ("import subprocess, sys, time\n"
            "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
            f"open({str(pid_file)!r}, 'w').write(str(c.pid))\n"
            "print('0/10 started', flush=True)\n"
            "time.sleep(60)\n")
    job = addon.process.BackgroundJob([sys.executable, "-c", code])
    t0 = time.monotonic()
    while not pid_file.exists() or not pid_file.read_text():
        assert time.monotonic() - t0 < 30
        time.sleep(0.05)
    child = int(pid_file.read_text())
    job.cancel()
    assert job.cancelled and job.proc.poll() is not None
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):  # the grandchild is gone too
        os.kill(child, 0)
        # a zombie still answers kill(0); reap check via /proc when it exists
        state = open(f"/proc/{child}/stat").read().split()[2]
        if state == "Z":
            raise ProcessLookupError


def test_toolkit_python(addon, tmp_path):
    tp = addon.process.toolkit_python
    assert tp(str(tmp_path / "nope"))[0] is None
    # in the project venv, this Python has torch and hoi_core: it is used without a preference
    assert tp("")[0] == sys.executable


def _planned_folder(root):
    from hoi_core.scene import spec

    d = root / "planned"
    spec.example_spec(d / "plan" / "000000", n_cameras=2, width=48, height=48, n_distractors=0)
    (d / "plan.json").write_text(json.dumps({"format": "hoi-plan", "version": 1, "frames": [
        {"id": "000000", "split": "train", "scene": "plan/000000/scene.json"}]}))
    return d


def test_render_planned_folder_and_import(registered, tmp_path, capsys):
    """The panel's render operator runs the *vendored* renderer in a child process, then imports
    the first frame's ground truth. Run from a script (headless) it prints the job's output and
    progress as they come (issue 17: it printed nothing until the end)."""
    import bpy

    planned = _planned_folder(tmp_path)
    s = bpy.context.scene.hoi.render
    s.mode, s.planned_dir, s.import_first = "PLANNED", str(planned), True
    capsys.readouterr()
    assert bpy.ops.hoi.render_dataset() == {"FINISHED"}
    out = capsys.readouterr().out
    assert "[HOI render] render 0/" in out and "[HOI render] render 1/1" in out, out[-2000:]
    assert "hoi-progress" not in out
    assert (planned / "frames" / "000000" / "views" / "01" / "rgb.png").is_file()
    coll = bpy.data.collections["HOI example"]  # the SceneSpec's id
    assert coll["hoi_source"] == "ground-truth"
    assert len([o for o in coll.all_objects if o.type == "CAMERA"]) == 2
    assert [o for o in coll.all_objects if o.type == "ARMATURE"]  # rigged from the stored joints
    st = bpy.context.window_manager.hoi_job
    assert not st.running and st.progress == pytest.approx(1.0)


def test_render_errors_are_reported(registered, tmp_path):
    import bpy

    s = bpy.context.scene.hoi.render
    s.mode, s.planned_dir = "PLANNED", str(tmp_path)
    with pytest.raises(RuntimeError, match="no plan.json"):
        bpy.ops.hoi.render_dataset()
    # a plan the renderer refuses: the child's error line reaches the report
    (tmp_path / "plan.json").write_text(json.dumps({"format": "hoi-plan", "version": 99, "frames": []}))
    with pytest.raises(RuntimeError, match="unsupported plan version"):
        bpy.ops.hoi.render_dataset()
    assert not bpy.context.window_manager.hoi_job.running


def test_reconstruct_input_errors(registered, tmp_path):
    import bpy

    from addon_fixtures import make_frame

    frame, _ = make_frame(tmp_path)
    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"  # the method whose checkpoint this checks
    s.frame_dir, s.checkpoint, s.views = str(frame), str(tmp_path / "missing.safetensors"), "0,1"
    with pytest.raises(RuntimeError, match="Checkpoint .* does not exist"):
        bpy.ops.hoi.reconstruct()
    ck = tmp_path / "model.safetensors"
    ck.write_bytes(b"")
    s.checkpoint, s.views = str(ck), "0;1"
    # the selection is hoi's to parse: the job fails with hoi reconstruct's own message
    with pytest.raises(RuntimeError, match=r"--views: unknown view '0;1' \(this frame has views 00, 01"):
        bpy.ops.hoi.reconstruct()
    s.views, s.frame_dir = "0,1", str(tmp_path)
    with pytest.raises(RuntimeError, match="Frame folder"):
        bpy.ops.hoi.reconstruct()


def test_reconstruct_runs_hoi_reconstruct(registered, tmp_path):
    """With a real (invalid) checkpoint the child `hoi reconstruct` fails and its error is reported;
    nothing is imported."""
    import bpy

    from addon_fixtures import make_frame

    frame, _ = make_frame(tmp_path)
    ck = tmp_path / "model.safetensors"
    ck.write_bytes(b"not a checkpoint")
    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"
    s.frame_dir, s.checkpoint, s.views, s.out_dir = str(frame), str(ck), "0,1", str(tmp_path / "rec")
    n = len(bpy.data.collections)
    with pytest.raises(RuntimeError, match="HOI reconstruct failed"):
        bpy.ops.hoi.reconstruct()
    assert len(bpy.data.collections) == n


def test_plan_and_render_mode(registered, tmp_path):
    """The panel's "Plan and render": a job file from the settings, `hoi render` in a child process
    (planning with real grasp synthesis, then Cycles), the first frame imported; the temporary
    job file is removed."""
    import glob
    import tempfile

    import bpy
    from PIL import Image

    s = bpy.context.scene.hoi.render
    s.mode, s.output_dir, s.name = "PLAN", str(tmp_path / "ds"), "panel"
    s.frames, s.seed, s.views, s.rig, s.side, s.categories = 1, 3, 2, "dexycb", "right", "obman"
    s.width, s.height, s.samples, s.denoise, s.clutter = 48, 48, 2, False, (0, 0)
    s.fast_grasp, s.grasp_candidates, s.import_first = True, 2, True
    before = set(glob.glob(os.path.join(tempfile.gettempdir(), "hoi-job-*")))
    assert bpy.ops.hoi.render_dataset() == {"FINISHED"}
    assert set(glob.glob(os.path.join(tempfile.gettempdir(), "hoi-job-*"))) == before
    ds = tmp_path / "ds"
    job = (ds / "job.toml").read_text()  # hoi plan's copy of the job the panel wrote
    assert "candidates = 2" in job and "fast = true" in job and "views = 2" in job
    index = [json.loads(x) for x in (ds / "index.jsonl").read_text().splitlines() if x.strip()]
    assert [r["id"] for r in index] == ["000000"]
    frame = ds / "frames" / "000000"
    for v in ("00", "01"):
        assert Image.open(frame / "views" / v / "rgb.png").size == (48, 48)
    assert not (frame / "views" / "02").exists()
    coll = bpy.data.collections["HOI 000000"]
    assert coll["hoi_source"] == "ground-truth"
    objs = [o for c in [coll, *coll.children] for o in c.objects]
    assert sorted(o["hoi_view"] for o in objs if o.type == "CAMERA") == ["00", "01"]
    assert [o for o in objs if o.type == "ARMATURE" and o.get("hoi_rig") == "model"]  # planned hand params
    assert not bpy.context.window_manager.hoi_job.running


def _two_frame_plan(root):
    from hoi_core.scene import spec

    d = root / "planned"
    frames = []
    for i in range(2):
        fid = f"{i:06d}"
        spec.example_spec(d / "plan" / fid, n_cameras=2, width=48, height=48, n_distractors=0)
        frames.append({"id": fid, "split": "train", "scene": f"plan/{fid}/scene.json"})
    (d / "plan.json").write_text(json.dumps({"format": "hoi-plan", "version": 1, "frames": frames}))
    return d


def test_modal_job_timer_drives_render_to_import(registered, tmp_path):
    """What the modal operator does in the UI, step by step: its timer callback (JobRun.handle
    with TIMER events) polls a real render child, reports progress to the panel state, and
    imports the first frame when the child ends. Other events pass through."""
    import bpy

    jobs = registered.operators.jobs
    ctx = bpy.context
    planned = _two_frame_plan(tmp_path)
    s = ctx.scene.hoi.render
    s.mode, s.planned_dir, s.import_first = "PLANNED", str(planned), True
    run = jobs.start_render(ctx)
    run.begin(ctx)
    run.add_timer(ctx)
    assert jobs._RUNNING["job"] is run and run._timer is not None
    assert not jobs.HOI_OT_render_dataset.poll(ctx)  # one job at a time
    st = ctx.window_manager.hoi_job
    assert st.running and st.kind == "HOI render"
    assert run.handle(ctx, "MOUSEMOVE") is None  # not a timer: nothing happens
    panel = []
    t0 = time.monotonic()
    while (result := run.handle(ctx, "TIMER")) is None:
        panel.append(st.progress)
        assert st.running and time.monotonic() - t0 < 120
        time.sleep(0.1)
    assert result == {"FINISHED"}
    assert any(0.0 < p < 1.0 for p in run.progress_seen), run.progress_seen  # 1/2 frames
    # the panel shows the latest value at each tick (the child may finish between two ticks)
    assert run.progress_seen[-1] == 1.0 and panel == sorted(panel) and st.progress == 1.0
    assert run.imported == "HOI example" and "HOI example" in bpy.data.collections
    assert (planned / "frames" / "000001" / "views" / "01" / "rgb.png").is_file()
    assert not st.running and st.progress == 1.0 and run._timer is None and jobs._RUNNING["job"] is None
    assert any("Rendered 2 frame(s)" in m for _, m in run.reports)


def test_modal_job_cancel(registered, svho_model, tmp_path):
    """Cancel from the panel while `hoi reconstruct` runs (from scene cameras): the child's
    process group is stopped, nothing is imported, the temporary frame and the result folder
    are gone."""
    import bpy

    from test_addon_reconstruct import artist_cameras

    jobs = registered.operators.jobs
    ctx = bpy.context
    _, wrist = artist_cameras(registered, svho_model["dataset"] / "frames" / "000000", ["00", "01"])
    s = ctx.scene.hoi.reconstruct
    s.source, s.checkpoint, s.out_dir = "SCENE", str(svho_model["checkpoint"]), str(tmp_path / "res")
    s.wrist = wrist
    n_colls, n_objs = len(bpy.data.collections), len(bpy.data.objects)
    run = jobs.start_reconstruct(ctx)
    run.begin(ctx)
    run.add_timer(ctx)
    temp_frame = run.cleanup[0]
    assert os.path.isfile(os.path.join(temp_frame, "scene", "views", "01", "camera.json"))
    assert run.handle(ctx, "TIMER") is None  # running
    assert bpy.ops.hoi.cancel_job() == {"FINISHED"}  # the panel's Cancel button
    assert run.handle(ctx, "TIMER") == {"CANCELLED"}
    assert run.job.cancelled and run.job.proc.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.killpg(run.job.proc.pid, 0)  # no process of its group is left
    assert not os.path.exists(temp_frame) and not (tmp_path / "res").exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".res.tmp-")]
    assert (len(bpy.data.collections), len(bpy.data.objects)) == (n_colls, n_objs)
    st = ctx.window_manager.hoi_job
    assert not st.running and st.message == "cancelled" and jobs._RUNNING["job"] is None
    assert ("WARNING", "HOI reconstruct cancelled") in run.reports
    # Esc: a release does nothing, one press asks, a second press within ESC_CONFIRM_S cancels
    run = jobs.start_reconstruct(ctx)
    run.begin(ctx)
    assert run.handle(ctx, "ESC", "RELEASE") is None and not run.job.cancelled
    assert run.handle(ctx, "ESC", "PRESS") is None and not run.job.cancelled
    assert "press Esc again to cancel HOI reconstruct and delete its unfinished result" in st.message
    assert run.handle(ctx, "ESC", "RELEASE") is None and not run.job.cancelled
    assert run.handle(ctx, "ESC", "PRESS") == {"CANCELLED"} and not os.path.exists(run.job.argv[4])
    # a first press long ago does not count as the confirmation
    run = jobs.start_reconstruct(ctx)
    run.begin(ctx)
    assert run.handle(ctx, "ESC") is None
    run._esc_at -= run.ESC_CONFIRM_S + 1
    assert run.handle(ctx, "ESC") is None and not run.job.cancelled
    assert run.handle(ctx, "ESC") == {"CANCELLED"}


def test_loading_a_file_cancels_the_running_job(registered, svho_model, tmp_path):
    """File › New/Open during a job (issue 17): the load_pre handler stops the child and removes the
    unfinished result; the panel is free again. The job operators are not REGISTER (no Repeat Last /
    Adjust Last re-running a whole job on the UI thread)."""
    import bpy

    from test_addon_reconstruct import artist_cameras

    jobs = registered.operators.jobs
    assert jobs._cancel_on_load in bpy.app.handlers.load_pre
    for op in (jobs.HOI_OT_reconstruct, jobs.HOI_OT_render_dataset):
        assert "REGISTER" not in op.bl_options and "UNDO" not in op.bl_options
    ctx = bpy.context
    _, wrist = artist_cameras(registered, svho_model["dataset"] / "frames" / "000000", ["00", "01"])
    s = ctx.scene.hoi.reconstruct
    s.source, s.checkpoint, s.out_dir = "SCENE", str(svho_model["checkpoint"]), str(tmp_path / "res")
    s.wrist = wrist
    run = jobs.start_reconstruct(ctx)
    run.begin(ctx)
    run.add_timer(ctx)
    temp_frame = run.cleanup[0]
    for handler in list(bpy.app.handlers.load_pre):   # what Blender runs first on File › New/Open
        handler(None, None) if handler is not jobs._cancel_on_load else handler(None)
    assert run.job.cancelled and run.job.proc.poll() is not None
    assert jobs._RUNNING["job"] is None and run._timer is None
    assert not os.path.exists(temp_frame) and not (tmp_path / "res").exists()
    assert not ctx.window_manager.hoi_job.running and jobs.HOI_OT_reconstruct.poll(ctx)


def test_unsaved_file_says_where_results_go(registered, svho_model, tmp_path, monkeypatch):
    """An unsaved .blend with no Result Folder: the result goes to the temporary folder, and the job
    says so when it begins (issue 17: it did silently)."""
    import bpy

    from test_addon_reconstruct import artist_cameras

    jobs = registered.operators.jobs
    ctx = bpy.context
    assert not bpy.data.filepath
    monkeypatch.setattr(jobs.tempfile, "gettempdir", lambda: str(tmp_path))
    _, wrist = artist_cameras(registered, svho_model["dataset"] / "frames" / "000000", ["00", "01"])
    s = ctx.scene.hoi.reconstruct
    s.method, s.source, s.checkpoint, s.out_dir, s.wrist = "SVHO", "SCENE", str(svho_model["checkpoint"]), "", wrist
    run = jobs.start_reconstruct(ctx)
    try:
        run.begin(ctx)
        assert run.output.startswith(os.path.join(str(tmp_path), "hoi-results", "scene-2cams-"))
        warn = [m for k, m in run.reports if k == "WARNING"]
        assert len(warn) == 1 and "not saved" in warn[0] and os.path.join(str(tmp_path), "hoi-results") in warn[0]
    finally:
        assert jobs.cancel_running(ctx)
