"""Background processes for long jobs (render a dataset, reconstruct), with progress and cancel.

:class:`BackgroundJob` runs a command in a child process (its own process group, so cancel stops
its children too) with ``HOI_PROGRESS=json`` set, reads its output on a thread, and keeps the latest
progress from the toolkit's machine-readable lines (``hoi-progress {"stage": "render", "done": 3,
"total": 8}``, hoi_core/progress.py); free text is never parsed for progress. The bpy side (a modal operator with
a timer, operators/jobs.py) polls it on the main thread; nothing here touches bpy, so the class is
safe off the main thread.

:func:`toolkit_python` picks the interpreter for the toolkit's torch commands;
:func:`render_command` builds the renderer's command for a planned folder.
"""
from __future__ import annotations

import collections
import importlib.util
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

def _progress_module():
    from . import core

    return core.progress()


def progress_record(line: str) -> dict | None:
    """The record of a machine-readable progress line (``hoi-progress {...}``, hoi_core/progress.py),
    else None. Free text is never read as progress (a Blender log's ``Sample 3/16`` is not the job's)."""
    return _progress_module().parse(line)


def status_text(rec: dict) -> str:
    """``"<stage> <done>/<total>[, N failed]"`` of a progress record."""
    extra = f", {rec['failed']} failed" if rec.get("failed") else ""
    return f"{rec.get('stage', '')} {rec['done']}/{rec['total']}{extra}"


def parse_progress(line: str) -> float | None:
    """The job's progress fraction from a progress line, else None."""
    rec = progress_record(line)
    return None if rec is None else rec.get("fraction")


class BackgroundJob:
    """A child process with captured output, progress and cancel."""

    def __init__(self, argv: list[str], cwd: str | None = None, env: dict | None = None,
                 pythonpath: str | None = None, tail: int = 200):
        self.argv = [str(a) for a in argv]
        full_env = dict(os.environ if env is None else env)
        full_env["PYTHONUNBUFFERED"] = "1"
        prog = _progress_module()
        full_env[prog.ENV] = prog.JSON   # the toolkit's machine-readable progress lines
        if pythonpath:
            old = full_env.get("PYTHONPATH")
            full_env["PYTHONPATH"] = pythonpath + (os.pathsep + old if old else "")
        kw = {}
        if os.name == "posix":
            kw["start_new_session"] = True
        else:  # pragma: no cover - Windows
            kw["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP
        self.started = time.monotonic()
        self.proc = subprocess.Popen(self.argv, cwd=cwd, env=full_env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)
        self.lines: collections.deque[str] = collections.deque(maxlen=tail)
        self.progress: float | None = None
        self.status: str = ""          # "<stage> <done>/<total>" of the last progress line
        self.cancelled = False
        self._queue: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        buf = b""
        stream = self.proc.stdout
        while True:
            chunk = stream.read1(4096) if hasattr(stream, "read1") else stream.read(1)
            if not chunk:
                break
            buf += chunk
            parts = re.split(rb"[\r\n]", buf)
            buf = parts.pop()
            for p in parts:
                if p.strip():
                    self._queue.put(p.decode("utf-8", "replace").rstrip())
        if buf.strip():
            self._queue.put(buf.decode("utf-8", "replace").rstrip())
        stream.close()

    def poll(self) -> list[str]:
        """New output lines since the last call, progress lines included (they update ``progress`` and
        ``status``; the other lines go to ``lines``)."""
        new = []
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                break
            new.append(line)
            rec = progress_record(line)
            if rec is None:
                self.lines.append(line)
                continue
            before = _progress_module().split(line)[0]
            if before.strip():      # another program's unfinished line glued to the record
                self.lines.append(before.rstrip())
            if rec.get("fraction") is not None:
                self.progress = rec["fraction"]
            self.status = status_text(rec)
        return new

    @property
    def returncode(self) -> int | None:
        """The exit status once the process has ended and all its output was read, else None."""
        rc = self.proc.poll()
        if rc is None or self._reader.is_alive():
            return None
        return rc

    @property
    def done(self) -> bool:
        return self.returncode is not None

    def wait(self, timeout: float | None = None) -> int | None:
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._reader.join(timeout=5.0)
        self.poll()
        return self.returncode

    def cancel(self, grace: float = 3.0) -> None:
        """Stop the process and its children: SIGTERM to the group, SIGKILL after ``grace`` s."""
        if self.proc.poll() is not None:
            return
        self.cancelled = True
        try:
            if os.name == "posix":
                os.killpg(self.proc.pid, signal.SIGTERM)
            else:  # pragma: no cover
                self.proc.terminate()
        except ProcessLookupError:
            return
        try:
            self.proc.wait(grace)
        except subprocess.TimeoutExpired:
            try:
                if os.name == "posix":
                    os.killpg(self.proc.pid, signal.SIGKILL)
                else:  # pragma: no cover
                    self.proc.kill()
            except ProcessLookupError:
                pass
            self.proc.wait()
        self._reader.join(timeout=5.0)

    def error_summary(self, n: int = 3) -> str:
        """The last lines starting with ``error:`` (the hoi CLI's user errors), else the tail."""
        errs = [ln for ln in self.lines if ln.lower().startswith("error")]
        pick = errs[-n:] if errs else list(self.lines)[-n:]
        return " | ".join(pick) or "no output"


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def toolkit_python(configured: str | None) -> tuple[str | None, str]:
    """(interpreter, how it was chosen) for the toolkit's heavy commands, or (None, why not).

    The preference wins; otherwise this process's own Python when it can import torch and the
    full toolkit (``hoi_core.cli.main``) — e.g. bpy as a module inside the toolkit's venv, or a
    Blender whose Python has the toolkit installed. It runs in a child process either way so the
    UI stays responsive and the job can be cancelled.
    """
    if configured:
        path = os.path.abspath(os.path.expanduser(configured))
        if not (os.path.isfile(path) and os.access(path, os.X_OK)):
            return None, f"the Toolkit Python in the preferences ({configured}) is not an executable file"
        return path, "preferences"
    if _importable("torch") and _importable("hoi_core.cli.main"):
        return sys.executable, "this Python (torch and hoi_core importable)"
    return None, ("no Python with the toolkit: set 'Toolkit Python' in the add-on preferences "
                  "(e.g. <repo>/.venv/bin/python)")


def render_command(planned_dir: str, blender_binary: str, vendor_root: str | None) -> tuple[list[str], str | None]:
    """(argv, PYTHONPATH) rendering a planned folder with the renderer.

    Inside a Blender application: ``blender -b --factory-startup -P render_jobs/run.py -- DIR``
    (run.py puts the vendored toolkit on sys.path). With bpy as a Python module (no Blender
    binary): ``python -m render_jobs DIR`` with the toolkit on PYTHONPATH.
    """
    if vendor_root is None:
        raise RuntimeError("render_jobs is not available (neither vendored nor in a checkout)")
    if blender_binary:
        run_py = os.path.join(vendor_root, "render_jobs", "run.py")
        return [blender_binary, "-b", "--factory-startup", "-P", run_py, "--", planned_dir], None
    return [sys.executable, "-m", "render_jobs", planned_dir], vendor_root


def write_job_toml(path: str, s) -> str:
    """Write a job file (docs/jobs.md) from the panel's render settings ``s``; returns its path."""
    cats = [c.strip() for c in s.categories.split(",") if c.strip()] or ["obman"]

    def q(x: str) -> str:
        return '"' + str(x).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lo, hi = sorted((int(s.clutter[0]), int(s.clutter[1])))
    text = "\n".join([
        "# written by the HOI Toolkit Blender add-on",
        "[job]", f"name = {q(s.name or 'blender')}", f"frames = {int(s.frames)}", f"seed = {int(s.seed)}", "",
        "[render]", f"width = {int(s.width)}", f"height = {int(s.height)}", f"samples = {int(s.samples)}",
        f"denoise = {'true' if s.denoise else 'false'}", "",
        "[scene]", f"views = {int(s.views)}", f"rig = {q(s.rig)}", f"clutter = [{lo}, {hi}]",
        f"side = {q(s.side)}", "",
        "[objects]", "categories = [" + ", ".join(q(c) for c in cats) + "]", "",
        "[grasp]", f"fast = {'true' if getattr(s, 'fast_grasp', True) else 'false'}",
        f"candidates = {int(getattr(s, 'grasp_candidates', 4))}", "",
    ])
    from . import core

    core._load("atomic").write_text(path, text)  # hoi_core.atomic (vendored): no temporary left on failure
    return path
