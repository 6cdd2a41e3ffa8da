"""Background jobs: the process runner (progress, cancel), and the panel's render and
reconstruct operators end to end with real child processes."""
from __future__ import annotations

import json
import os
import sys
import time

import pytest


def test_progress_parsing(addon):
    pp = addon.process.parse_progress
    assert pp("render 0/1: 3/8 frames, 2.00 frames/s, ETA 3 s, 0 failed") == pytest.approx(3 / 8)
    assert pp("render 0/1:  38%|###8      | 3/8 [00:01<00:02,  2.1frame/s]") == pytest.approx(3 / 8)
    assert pp("decoding 45%") == pytest.approx(0.45)
    assert pp("loading checkpoint") is None


def test_background_job_progress_and_output(addon):
    code = ("import sys, time\n"
            "for i in range(1, 5):\n"
            "    sys.stderr.write(f'\\rwork: {i}/4 frames'); sys.stderr.flush(); time.sleep(0.05)\n"
            "print('\\nall done')\n")
    job = addon.process.BackgroundJob([sys.executable, "-c", code])
    assert job.wait(30) == 0
    assert job.progress == pytest.approx(1.0)
    assert list(job.lines)[-1] == "all done"
    assert "work: 1/4 frames" in job.lines  # carriage-return updates are split into lines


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


def test_render_planned_folder_and_import(registered, tmp_path):
    """The panel's render operator runs the *vendored* renderer in a child process, then imports
    the first frame's ground truth."""
    import bpy

    planned = _planned_folder(tmp_path)
    s = bpy.context.scene.hoi.render
    s.mode, s.planned_dir, s.import_first = "PLANNED", str(planned), True
    assert bpy.ops.hoi.render_dataset() == {"FINISHED"}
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
    s.frame_dir, s.checkpoint, s.views = str(frame), str(tmp_path / "missing.safetensors"), "0,1"
    with pytest.raises(RuntimeError, match="Checkpoint .* does not exist"):
        bpy.ops.hoi.reconstruct()
    ck = tmp_path / "model.safetensors"
    ck.write_bytes(b"")
    s.checkpoint, s.views = str(ck), "0;1"
    with pytest.raises(RuntimeError, match="Views"):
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
    s.frame_dir, s.checkpoint, s.views, s.out_dir = str(frame), str(ck), "0,1", str(tmp_path / "rec")
    n = len(bpy.data.collections)
    with pytest.raises(RuntimeError, match="HOI reconstruct failed"):
        bpy.ops.hoi.reconstruct()
    assert len(bpy.data.collections) == n
