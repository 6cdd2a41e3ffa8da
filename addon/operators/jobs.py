"""Render a dataset and reconstruct a frame in a background process, with progress and cancel.

Invoked from the UI, these are modal operators: a timer polls the child process on the main
thread, shows progress in the status bar and the panel, and Esc pressed twice (or the panel's Cancel
button) stops it; loading a file stops it too (``load_pre``). Called from a script or in background
mode (``execute``), they run to completion, printing the job's output and progress as they come.
When a job succeeds its output is imported (the first rendered frame's ground truth, or the
reconstruction result).
"""
from __future__ import annotations

import glob
import os
import re
import shutil
import tempfile
import time

import bpy

from .. import core, prefs, process, props, scene_frame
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


class JobRun:
    """One background job from start to import: the state the modal operator's timer drives.

    ``handle(context, event_type)`` is the whole body of the modal callback (``"TIMER"`` polls
    the child, updates ``window_manager.hoi_job``, the status bar and the progress cursor;
    ``"ESC"`` or the panel's Cancel stops it) and returns the operator's final result once the
    job has ended (None while it runs). ``finish(context, run)`` imports the output of a job that
    succeeded; ``cleanup`` folders are removed when the run ends, whatever the outcome; when it
    failed or was cancelled ``result_dir`` (with the result writer's ``.NAME.tmp-*`` folders beside
    it, and ``made_parent`` when that is left empty) is removed too. Reports go to ``report`` (the
    operator's ``self.report``) and are kept in ``reports``.
    """

    def __init__(self, label: str, job, finish=None, cleanup=(), output: str = "", result_dir: str = "",
                 made_parent: str = "", report=None, notes=()):
        self.label, self.job, self._finish, self.output = label, job, finish, output
        self.cleanup = list(cleanup)
        self.result_dir, self.made_parent = result_dir, made_parent
        self.imported: str | None = None
        self.reports: list[tuple[str, str]] = []
        self.progress_seen: list[float] = []
        self.result: set | None = None
        self._report_fn = report
        self._timer = None
        self._esc_at: float | None = None
        self.notes = list(notes)          # warnings reported when the job begins
        self._printed_status = ""

    def report(self, kind: set, msg: str) -> None:
        self.reports.append((next(iter(kind)), msg))
        if self._report_fn is not None:
            try:
                self._report_fn(kind, msg)
            except ReferenceError:   # the operator is gone (a file was loaded): keep the report here
                self._report_fn = None

    # -- life cycle ------------------------------------------------------------------------------
    def begin(self, context) -> None:
        if _RUNNING["job"] is not None:
            self.job.cancel()
            self._remove_temp(failed=True)
            raise UserError("Another HOI job is running; cancel it first")
        _RUNNING["job"] = self
        st = context.window_manager.hoi_job
        st.running, st.kind, st.progress, st.cancel_requested = True, self.label, 0.0, False
        st.message = "starting"
        self.report({"INFO"}, f"{self.label}: " + " ".join(self.job.argv))
        for note in self.notes:
            self.report({"WARNING"}, note)

    def add_timer(self, context, interval: float = 0.25) -> None:
        wm = context.window_manager
        self._timer = wm.event_timer_add(interval, window=context.window)
        try:
            wm.progress_begin(0, 100)
        except (AttributeError, RuntimeError):
            pass

    def step(self, context) -> list[str]:
        """Poll the child once: update the panel, the status bar and the progress cursor. Returns the
        new output lines (progress lines included)."""
        job = self.job
        new_lines = job.poll()
        st = context.window_manager.hoi_job
        # every progress value the child printed, even several between two timer ticks
        for p in (process.parse_progress(line) for line in new_lines):
            if p is not None and (not self.progress_seen or self.progress_seen[-1] != p):
                self.progress_seen.append(p)
        if job.progress is not None:
            st.progress = job.progress
        last = job.lines[-1] if job.lines else "running"
        st.message = (job.status or last)[-120:]
        pct = f"{100 * job.progress:.0f}%" if job.progress is not None else "..."
        _status(context, f"{self.label}: {pct}  {st.message}   (Esc to cancel)")
        if job.progress is not None:
            try:
                context.window_manager.progress_update(int(100 * job.progress))
            except (AttributeError, RuntimeError):
                pass
        _redraw(context)
        return new_lines

    #: a second Esc press within this many seconds confirms the cancel
    ESC_CONFIRM_S = 3.0

    def handle(self, context, event_type: str, event_value: str = "PRESS") -> set | None:
        """The modal callback: returns the operator's result when the job has ended, else None.

        Esc cancels only when *pressed* twice within :attr:`ESC_CONFIRM_S` seconds (the first press asks
        in the status bar): a stray Esc release, or one Esc meant for a menu, never stops a job or
        deletes its output. The panel's Cancel button cancels at once."""
        st = context.window_manager.hoi_job
        if st.cancel_requested:
            self.job.cancel()
            return self.conclude(context)
        if event_type == "ESC":
            if event_value != "PRESS":
                return None
            now = time.monotonic()
            if self._esc_at is not None and now - self._esc_at <= self.ESC_CONFIRM_S:
                self.job.cancel()
                return self.conclude(context)
            self._esc_at = now
            what = " and delete its unfinished result" if self.result_dir else ""
            st.message = f"press Esc again to cancel {self.label}{what}"
            _status(context, f"{self.label}: press Esc again within {self.ESC_CONFIRM_S:.0f} s to cancel{what}")
            _redraw(context)
            return None
        if event_type != "TIMER":
            return None
        self.step(context)
        if self.job.done:
            self.job.poll()
            return self.conclude(context)
        return None

    def run_to_end(self, context) -> set:
        """Scripts and background mode: wait for the job (Ctrl C cancels it), printing its output and
        progress as they come (not only at the end)."""
        try:
            while True:
                ended = self.job.done          # then this last poll reads every remaining line
                self._echo(self.step(context))
                if ended:
                    break
                time.sleep(0.25)
        except KeyboardInterrupt:
            self.job.cancel()
            self.job.wait(10)
        return self.conclude(context)

    def _echo(self, new_lines: list[str]) -> None:
        for line in new_lines:
            rec = process.progress_record(line)
            if rec is None:
                print(f"[{self.label}] {line}", flush=True)
                continue
            before = core.progress().split(line)[0]
            if before.strip():
                print(f"[{self.label}] {before.rstrip()}", flush=True)
            text = process.status_text(rec)
            if text != self._printed_status:
                self._printed_status = text
                print(f"[{self.label}] {text}", flush=True)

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
        if _RUNNING["job"] is self:
            _RUNNING["job"] = None
        _redraw(context)

    def _remove_temp(self, failed: bool) -> None:
        for d in self.cleanup:
            shutil.rmtree(d, ignore_errors=True)
        self.cleanup = []
        if failed and self.result_dir:
            parent, name = os.path.split(self.result_dir)
            shutil.rmtree(self.result_dir, ignore_errors=True)
            for d in glob.glob(os.path.join(glob.escape(parent), glob.escape(f".{name}.tmp-") + "*")):
                shutil.rmtree(d, ignore_errors=True)
            if self.made_parent:
                try:
                    os.rmdir(self.made_parent)  # only when empty
                except OSError:
                    pass

    def conclude(self, context) -> set:
        job = self.job
        self._end(context)
        st = context.window_manager.hoi_job
        if job.cancelled:
            self._remove_temp(failed=True)
            st.message = "cancelled"
            self.report({"WARNING"}, f"{self.label} cancelled")
            self.result = {"CANCELLED"}
        elif job.returncode != 0:
            self._remove_temp(failed=True)
            msg = job.error_summary()
            st.message = f"failed: {msg}"[:200]
            self.report({"ERROR"}, f"{self.label} failed (exit {job.returncode}): {msg}")
            self.result = {"CANCELLED"}
        else:
            st.progress = 1.0
            try:
                self.result = self._finish(context, self) if self._finish is not None else {"FINISHED"}
            except Exception as e:  # the job ran; importing its output failed
                self.report({"ERROR"}, f"{self.label} finished but importing its output failed: {e}")
                self.result = {"CANCELLED"}
            finally:
                self._remove_temp(failed=False)
            st.message = "done" if self.result == {"FINISHED"} else st.message
        return self.result


class _JobOperator:
    """Mixin: subclasses define ``start(context) -> JobRun`` (raising UserError for bad input)."""

    _run = None

    @classmethod
    def poll(cls, context):
        return _RUNNING["job"] is None

    def _begin(self, context) -> bool:
        if _RUNNING["job"] is not None:
            self.report({"ERROR"}, "Another HOI job is running; cancel it first")
            return False
        try:
            run = self.start(context)
            run._report_fn = self.report
            run.begin(context)
        except (UserError, OSError, RuntimeError) as e:
            self.report({"ERROR"}, str(e))
            return False
        self._run = run
        return True

    # -- UI: modal with a timer ----------------------------------------------------------------
    def invoke(self, context, event):
        if not self._begin(context):
            return {"CANCELLED"}
        self._run.add_timer(context)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        result = self._run.handle(context, event.type, event.value)
        return {"PASS_THROUGH"} if result is None else result

    def cancel(self, context):
        """Blender ends the modal operator (File › New/Open, the window closes): stop the job."""
        cancel_running(context, "Blender ended the operator")

    # -- scripts / background mode: run to completion --------------------------------------------
    def execute(self, context):
        if not self._begin(context):
            return {"CANCELLED"}
        return self._run.run_to_end(context)


def _import_folder(run: JobRun, context, path: str) -> set:
    try:
        done = import_result.import_paths(context, [path])
    except core.result().InputError as e:
        run.report({"ERROR"}, f"Import of {path} failed: {e}")
        return {"CANCELLED"}
    coll, messages = done[0]
    run.imported = coll.name
    _undo_push(f"{run.label}: import {coll.name}")
    run.report({"INFO"}, f"Imported {coll.name}: " + "; ".join(messages or ["ok"]))
    return {"FINISHED"}


def _finish_render(context, run: JobRun) -> set:
    frames = sorted(d for d in glob.glob(os.path.join(run.output, "frames", "*"))
                    if os.path.isdir(d) and not os.path.basename(d).startswith("."))
    run.report({"INFO"}, f"Rendered {len(frames)} frame(s) into {run.output}")
    if frames and context.scene.hoi.render.import_first:
        return _import_folder(run, context, frames[0])
    return {"FINISHED"}


def start_render(context) -> JobRun:
    """The panel's render job (not begun): a planned folder rendered by the bundled renderer, or
    ``hoi render`` of a job file written from the settings (temporary, removed at the end)."""
    s = context.scene.hoi.render
    if s.mode == "PLANNED":
        planned = _abs(s.planned_dir)
        if not os.path.isfile(os.path.join(planned, "plan.json")):
            raise UserError(f"Planned folder {planned or '(empty)'}: no plan.json (run `hoi plan` first)")
        argv, pypath = process.render_command(planned, bpy.app.binary_path, core.toolkit_root())
        return JobRun("HOI render", process.BackgroundJob(argv, pythonpath=pypath), _finish_render, output=planned)
    out = _abs(s.output_dir)
    if not out:
        raise UserError("Choose an output folder for the dataset")
    py, why = process.toolkit_python(getattr(prefs.get(context), "python_path", ""))
    if py is None:
        raise UserError(f"Cannot plan scenes: {why}")
    os.makedirs(out, exist_ok=True)
    job_dir = tempfile.mkdtemp(prefix="hoi-job-")
    try:
        toml = process.write_job_toml(os.path.join(job_dir, "job.toml"), s)
        job = process.BackgroundJob([py, "-m", "hoi_core", "render", toml, "--out", out])
    except BaseException:
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    # the dataset folder is kept on cancel: `hoi render` resumes where it stopped
    return JobRun("HOI render", job, _finish_render, cleanup=[job_dir], output=out)


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def _finish_reconstruct(context, run: JobRun) -> set:
    return _import_folder(run, context, run.output)


def _results_root(context) -> tuple[str, str]:
    """Where results go without a Result Folder: ``hoi-results/`` beside the saved .blend, else in the
    system's temporary folder — with a warning saying so (the second value; empty when saved)."""
    blend = bpy.data.filepath
    if blend:
        return os.path.join(os.path.dirname(os.path.abspath(blend)), "hoi-results"), ""
    root = os.path.join(tempfile.gettempdir(), "hoi-results")
    return root, (f"The .blend file is not saved: the result goes to the temporary folder {root} "
                  "(save the file, or set a Result Folder, to keep it beside your work)")


def method_args(s) -> list[str]:
    """``--method`` and the options of the panel's Method (``s``: the reconstruct settings), the
    checkpoint apart: SVHO runs under its protocol, in the annotated wrist frame (``--wrist gt``;
    for scene cameras the Wrist object, written as the frame's annotation); Image only and iHOI
    estimate the wrist from the images (the CLI's default ``--wrist estimate``)."""
    args = ["--method", props.RECONSTRUCT_METHODS[s.method]]
    if s.method == "SVHO":
        args += ["--wrist", "gt"]
    elif s.method == "IHOI" and not s.refine:
        args.append("--no-refine")
    elif s.method == "IMAGE_ONLY" and s.prior:
        args.append("--prior")      # the shipped prior; a bad category fails the job with hoi's message
        if s.prior_category.strip():
            args += ["--prior-category", s.prior_category.strip()]
    return args


def uses_checkpoint(s) -> bool:
    """Whether the panel's Checkpoint applies to its Method (SVHO's or iHOI's model; the image-only
    route's shipped models have no setting in the panel)."""
    return s.method in ("SVHO", "IHOI")


def _write_scene_frame(context, s, frame: str) -> dict:
    """The scene's cameras as a frame folder. SVHO needs the wrist frame; Image only and iHOI take
    only the hand side from it and, when the scene has none, get a frame of cameras and images only
    (right hand)."""
    return scene_frame.write_frame(context, frame, wrist=s.wrist, require_wrist=s.method == "SVHO")


def start_reconstruct(context) -> JobRun:
    """The panel's reconstruct job (not begun): ``hoi reconstruct --method …`` of a frame folder, or
    of a temporary frame written from the scene's cameras (:mod:`scene_frame`, removed at the end)."""
    s = context.scene.hoi.reconstruct
    ckpt = _abs(s.checkpoint) if uses_checkpoint(s) and s.checkpoint.strip() else ""
    if ckpt and not os.path.exists(ckpt):
        raise UserError(f"Checkpoint {ckpt} does not exist (leave it empty for the shipped model)")
    py, why = process.toolkit_python(getattr(prefs.get(context), "python_path", ""))
    if py is None:
        raise UserError(f"Cannot reconstruct: {why}")
    out = _abs(s.out_dir).rstrip(os.sep)
    stamp = time.strftime("%H%M%S")
    temp, notes = [], []
    if s.source == "SCENE":
        tmp = tempfile.mkdtemp(prefix="hoi-scene-frame-")
        temp.append(tmp)
        frame = os.path.join(tmp, "scene")
        try:
            info = _write_scene_frame(context, s, frame)
        except scene_frame.SceneFrameError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise UserError(f"Reconstruct from scene cameras: {e}") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        views = ",".join(str(i) for i in range(len(info["cameras"])))
        if not out:
            root, note = _results_root(context)
            out = os.path.join(root, f"scene-{len(info['cameras'])}cams-{stamp}")
            notes.extend([note] if note else [])
    else:
        frame = _abs(s.frame_dir).rstrip(os.sep)
        if s.method == "SVHO":  # the annotated wrist frame is read from the frame's files
            if not import_result.is_frame_dir(frame):
                raise UserError(f"Frame folder {frame or '(empty)'}: expected scene.json and views/ inside")
        elif not (frame and os.path.isdir(os.path.join(frame, "views"))):
            raise UserError(f"Frame folder {frame or '(empty)'}: expected views/ inside "
                            "(views/NN/rgb.png + camera.json)")
        # passed as typed: `hoi reconstruct` parses the selection (indices, view names or "all") and a
        # bad one fails the job with hoi's own message, which the report shows
        views = ",".join(v.strip() for v in s.views.split(",") if v.strip()) or "all"
        if not out:
            dataset = os.path.dirname(os.path.dirname(frame))
            tag = _UNSAFE.sub("-", views.replace(",", "-"))[:40]
            out = os.path.join(dataset + "-results", f"{os.path.basename(frame)}-v{tag}-{stamp}")
    if os.path.isdir(out) and os.listdir(out):
        for t in temp:
            shutil.rmtree(t, ignore_errors=True)
        raise UserError(f"Result folder {out} is not empty: choose another one")
    parent = os.path.dirname(out)
    made_parent = not os.path.isdir(parent)
    try:
        os.makedirs(parent, exist_ok=True)
        texture = ["--texture", "--texture-size", str(int(s.texture_size))] if s.texture else []
        checkpoint = ["--checkpoint", ckpt] if ckpt else []
        job = process.BackgroundJob([py, "-m", "hoi_core", "reconstruct", frame, "--views", views,
                                     *method_args(s), *checkpoint, "--out", out, *texture])
    except BaseException:
        for t in temp:
            shutil.rmtree(t, ignore_errors=True)
        raise
    # a cancelled or failed job leaves no result: its folder (absent or empty before), the result
    # writer's temporary folders beside it and a results folder made for it are removed
    return JobRun("HOI reconstruct", job, _finish_reconstruct, cleanup=temp, output=out,
                  result_dir=out, made_parent=parent if made_parent else "", notes=notes)


def cancel_running(context=None, why: str = "") -> bool:
    """Stop the running job, if any (its process group, temporary folders, unfinished result) and end
    its modal state. Returns whether there was one."""
    run = _RUNNING["job"]
    if run is None:
        return False
    run.job.cancel()
    try:
        run.conclude(context or bpy.context)
    except (AttributeError, ReferenceError, RuntimeError):   # no window manager left (quitting)
        run._remove_temp(failed=True)
        _RUNNING["job"] = None
    if why:
        print(f"[{run.label}] cancelled: {why}", flush=True)
    return True


@bpy.app.handlers.persistent
def _cancel_on_load(*_args) -> None:
    """load_pre: a job must not outlive the file it was started from (it would import its output into
    the next file, or stay 'running' for ever with its timer gone)."""
    cancel_running(bpy.context, "a file is being loaded")


def _undo_push(label: str) -> None:
    """The import as one undo step (the job operators are not REGISTER/UNDO: see HOI_OT_render_dataset)."""
    try:
        bpy.ops.ed.undo_push(message=label)
    except (RuntimeError, AttributeError):   # background mode has no undo stack
        pass


class HOI_OT_render_dataset(_JobOperator, bpy.types.Operator):
    """Render a synthetic hand-object dataset in a background process"""

    bl_idname = "hoi.render_dataset"
    bl_label = "Render Dataset"
    # not REGISTER/UNDO: Repeat Last / Adjust Last would run the whole job again, synchronously, on the
    # UI thread; the import at the end pushes its own undo step
    bl_options = set()

    def start(self, context):
        return start_render(context)


class HOI_OT_reconstruct(_JobOperator, bpy.types.Operator):
    """Reconstruct hand and object from a frame's views or the scene's cameras (hoi reconstruct) and import it"""

    bl_idname = "hoi.reconstruct"
    bl_label = "Reconstruct"
    bl_options = set()   # see HOI_OT_render_dataset

    def start(self, context):
        return start_reconstruct(context)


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
    if _cancel_on_load not in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.append(_cancel_on_load)


def unregister():
    if _cancel_on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_cancel_on_load)
    run = _RUNNING["job"]
    if run is not None:  # never leave a child process (or its temporary folders) behind
        run.job.cancel()
        run._remove_temp(failed=True)
        _RUNNING["job"] = None
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
