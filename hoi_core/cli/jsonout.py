"""``--json``: one JSON object on stdout instead of the human summary (for scripts).

Every command that writes or checks something takes ``--json``; the object holds what its last lines
say, with plain keys, and is the only thing it prints on stdout: :func:`guard` (applied by
``hoi_core.cli.main``) sends the command's other prints to stderr, where logs, progress and errors go;
errors keep their exit status 2.
"""
from __future__ import annotations

import contextlib
import json
import sys


def add(p) -> None:
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (the command's summary) on stdout instead of text")


_state = {"stdout": None, "emitted": False}


@contextlib.contextmanager
def guard(args):
    """Around a command (``hoi_core.cli.main``): with ``--json``, everything the command prints with
    ``print`` goes to stderr and only :func:`emit`'s object reaches stdout. Yields a callable that says
    whether the summary was emitted."""
    if not getattr(args, "json", False):
        yield lambda: True
        return
    _state.update(stdout=sys.stdout, emitted=False)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield lambda: _state["emitted"]
    finally:
        _state["stdout"] = None


def quiet_rank() -> None:
    """A process that leaves the summary to another (rank > 0 of a data-parallel run): nothing to emit."""
    _state["emitted"] = True


def emit(args, obj: dict, text: str | None = None, file=None) -> None:
    """The summary: ``obj`` as one JSON line with ``--json``, else ``text`` (when given)."""
    if getattr(args, "json", False):
        print(json.dumps(obj, sort_keys=True, default=str), file=_state["stdout"] or sys.stdout, flush=True)
        _state["emitted"] = True
    elif text is not None:
        print(text, file=file or sys.stdout, flush=True)


def last_object(text: str) -> dict | None:
    """The last line of ``text`` that is a JSON object (a child command's summary, e.g. the renderer's
    ``{"rendered": …}`` after Blender's log lines), else None."""
    for line in reversed(text.strip().splitlines()):
        try:
            obj = json.loads(line)
        except ValueError:
            continue
        if isinstance(obj, dict):
            return obj
    return None
