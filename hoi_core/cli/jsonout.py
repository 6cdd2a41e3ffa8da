"""``--json``: one JSON object on stdout instead of the human summary (for scripts).

The commands a pipeline drives (``hoi plan``, ``hoi render``, ``hoi dataset check``, ``hoi dataset merge``,
``hoi reconstruct``) take ``--json``; the object holds what their last line says, with plain keys, and
is the only thing they print on stdout (logs, progress and errors stay on stderr; errors keep their exit
status 2).
"""
from __future__ import annotations

import json
import sys


def add(p) -> None:
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (the command's summary) on stdout instead of text")


def emit(args, obj: dict, text: str | None = None, file=None) -> None:
    """The summary: ``obj`` as one JSON line with ``--json``, else ``text`` (when given)."""
    if getattr(args, "json", False):
        print(json.dumps(obj, sort_keys=True, default=str), flush=True)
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
