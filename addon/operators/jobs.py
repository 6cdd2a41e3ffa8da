"""Render a dataset and reconstruct a frame in a background process, with progress and cancel.

Invoked from the UI, these are modal operators: a timer polls the child process on the main
thread, shows progress in the status bar and the panel, and Esc (or the panel's Cancel button)
stops it. Called from a script or in background mode (``execute``), they run to completion.
When a job succeeds its output is imported (the first rendered frame's ground truth, or the
reconstruction result).
"""
from __future__ import annotations

import glob
import os
import re
import tempfile
import time

import bpy

from .. import core, prefs, process
from . import import_result

_RUNNING: dict = {"job": None}  # one background job at a time


class UserError(Exception):
    pass


def _abs(p: str) -> str:
    return os.path.abspath(bpy.path.abspath(p)) if p else ""


def _status(context, text: str | None) -> None:
    ws = getattr(context, "workspace", None)
    if ws is not None:
        try:
            ws.status_text_set(text)
        except (AttributeError, RuntimeError):
            pass


def _redraw(context) -> None:
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type in ("VIEW_3D", "STATUSBAR"):
            area.tag_redraw()


class _JobOperator:
    """Mixin: subclasses define ``label``, ``start(context) -> BackgroundJob`` and
    ``finish(context, job) -> set``."""

    label = "HOI job"
    _timer = None
    _job = None

    @classmethod
    def poll(cls, context):
        return _RUNNING["job"] is None

    def _begin(self, context) -> bool:
        if _RUNNING["job"] is not None:
            self.report({"ERROR"}, "Another HOI job is running; cancel it first")
            return False
        try:
            self._job = self.start(context)
        except (UserError, OSError, RuntimeError) as e:
            self.report({"ERROR"}, str(e))
            return False
        _RUNNING["job"] = self._job
        st = context.window_manager.hoi_job
        st.running, st.kind, st.progress, st.cancel_requested = True, self.label, 0.0, False
        st.message = "starting"
        self.report({"INFO"}, f"{self.label}: " + " ".join(self._job.argv))
        return True

    def _step(self, context) -> None:
        job = self._job
        job.poll()
        st = context.window_manager.hoi_job
        if job.progress is not None:
            st.progress = job.progress
        last = job.lines[-1] if job.lines else "running"
        st.message = last[-120:]
        pct = f"{100 * job.progress:.0f}%" if job.progress is not None else "..."
        _status(context, f"{self.label}: {pct}  {st.message}   (Esc to cancel)")
        if job.progress is not None:
            try:
                context.window_manager.progress_update(int(100 * job.progress))
            except (AttributeError, RuntimeError):
                pass
        _redraw(context)

    def _end(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
            try:
                wm.progress_end()
            except (AttributeError, RuntimeError):
                pass
        _status(context, None)
        st = wm.hoi_job
        st.running, st.cancel_requested = False, False
        _RUNNING["job"] = None
        _redraw(context)

    def _conclude(self, context) -> set:
        job = self._job
        self._end(context)
        if job.cancelled:
            context.window_manager.hoi_job.message = "cancelled"
            self.report({"WARNING"}, f"{self.label} cancelled")
            return {"CANCELLED"}
        if job.returncode != 0:
            msg = job.error_summary()
            context.window_manager.hoi_job.message = f"failed: {msg}"[:200]
            self.report({"ERROR"}, f"{self.label} failed (exit {job.returncode}): {msg}")
            return {"CANCELLED"}
        context.window_manager.hoi_job.progress = 1.0
        try:
            return self.finish(context, job)
        except Exception as e:  # the job ran; importing its output failed
            self.report({"ERROR"}, f"{self.label} finished but importing its output failed: {e}")
            return {"CANCELLED"}

    # -- UI: modal with a timer ----------------------------------------------------------------
    def invoke(self, context, event):
        if not self._begin(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        try:
            wm.progress_begin(0, 100)
        except (AttributeError, RuntimeError):
            pass
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        st = context.window_manager.hoi_job
        if event.type == "ESC" or st.cancel_requested:
            self._job.cancel()
            return self._conclude(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._step(context)
        if self._job.done:
            self._job.poll()
            return self._conclude(context)
        return {"PASS_THROUGH"}

    # -- scripts / background mode: run to completion --------------------------------------------
    def execute(self, context):
        if not self._begin(context):
            return {"CANCELLED"}
        try:
            while self._job.wait(0.25) is None:
                self._step(context)
            self._step(context)
        except KeyboardInterrupt:
            self._job.cancel()
        return self._conclude(context)


def _import_folder(op, context, path: str) -> set:
    try:
        done = import_result.import_paths(context, [path])
    except core.result().InputError as e:
        op.report({"ERROR"}, f"Import of {path} failed: {e}")
        return {"CANCELLED"}
    coll, messages = done[0]
    op.report({"INFO"}, f"Imported {coll.name}: " + "; ".join(messages or ["ok"]))
    return {"FINISHED"}


class HOI_OT_render_dataset(_JobOperator, bpy.types.Operator):
    """Render a synthetic hand-object dataset in a background process"""

    bl_idname = "hoi.render_dataset"
    bl_label = "Render Dataset"
    bl_options = {"REGISTER", "UNDO"}
    label = "HOI render"

    def start(self, context):
        s = context.scene.hoi.render
        if s.mode == "PLANNED":
            planned = _abs(s.planned_dir)
            if not os.path.isfile(os.path.join(planned, "plan.json")):
                raise UserError(f"Planned folder {planned or '(empty)'}: no plan.json (run `hoi plan` first)")
            argv, pypath = process.render_command(planned, bpy.app.binary_path, core.toolkit_root())
            self.output = planned
            return process.BackgroundJob(argv, pythonpath=pypath)
        out = _abs(s.output_dir)
        if not out:
            raise UserError("Choose an output folder for the dataset")
        py, why = process.toolkit_python(getattr(prefs.get(context), "python_path", ""))
        if py is None:
            raise UserError(f"Cannot plan scenes: {why}")
        os.makedirs(out, exist_ok=True)
        job_dir = tempfile.mkdtemp(prefix="hoi-job-")
        toml = process.write_job_toml(os.path.join(job_dir, "job.toml"), s)
        self.output = out
        return process.BackgroundJob([py, "-m", "hoi_core", "render", toml, "--out", out])

    def finish(self, context, job):
        frames = sorted(d for d in glob.glob(os.path.join(self.output, "frames", "*"))
                        if os.path.isdir(d) and not os.path.basename(d).startswith("."))
        self.report({"INFO"}, f"Rendered {len(frames)} frame(s) into {self.output}")
        if frames and context.scene.hoi.render.import_first:
            return _import_folder(self, context, frames[0])
        return {"FINISHED"}


_VIEWS = re.compile(r"^\s*\d+\s*(,\s*\d+\s*)*$")


class HOI_OT_reconstruct(_JobOperator, bpy.types.Operator):
    """Reconstruct hand and object from the chosen views of a frame (hoi reconstruct) and import it"""

    bl_idname = "hoi.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}
    label = "HOI reconstruct"

    def start(self, context):
        s = context.scene.hoi.reconstruct
        ckpt, frame = _abs(s.checkpoint), _abs(s.frame_dir).rstrip(os.sep)
        if not os.path.exists(ckpt) or not s.checkpoint:
            raise UserError(f"Checkpoint {ckpt or '(empty)'} does not exist")
        if not import_result.is_frame_dir(frame):
            raise UserError(f"Frame folder {frame or '(empty)'}: expected scene.json and views/ inside")
        if not _VIEWS.match(s.views):
            raise UserError(f"Views {s.views!r}: expected comma-separated indices such as 0,2,5")
        views = ",".join(v.strip() for v in s.views.split(","))
        out = _abs(s.out_dir)
        if not out:
            dataset = os.path.dirname(os.path.dirname(frame))
            out = os.path.join(dataset + "-results",
                               f"{os.path.basename(frame)}-v{views.replace(',', '-')}-{time.strftime('%H%M%S')}")
        py, why = process.toolkit_python(getattr(prefs.get(context), "python_path", ""))
        if py is None:
            raise UserError(f"Cannot reconstruct: {why}")
        os.makedirs(os.path.dirname(out), exist_ok=True)
        self.output = out
        return process.BackgroundJob([py, "-m", "hoi_core", "reconstruct", frame, "--views", views,
                                      "--checkpoint", ckpt, "--out", out])

    def finish(self, context, job):
        return _import_folder(self, context, self.output)


class HOI_OT_cancel_job(bpy.types.Operator):
    """Cancel the running HOI background job"""

    bl_idname = "hoi.cancel_job"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return _RUNNING["job"] is not None

    def execute(self, context):
        context.window_manager.hoi_job.cancel_requested = True
        return {"FINISHED"}


CLASSES = (HOI_OT_render_dataset, HOI_OT_reconstruct, HOI_OT_cancel_job)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)


def unregister():
    job = _RUNNING["job"]
    if job is not None:  # never leave a child process behind
        job.cancel()
        _RUNNING["job"] = None
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
