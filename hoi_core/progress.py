"""Machine-readable progress lines for programs that run the toolkit (the Blender extension, scripts).

With ``HOI_PROGRESS=json`` in the environment, the long commands (``hoi plan``, ``hoi render``,
``python -m render_jobs``, ``hoi reconstruct``) write one line per step to stderr::

    hoi-progress {"stage": "render", "done": 3, "total": 8, "failed": 0}

(``stage``: what is running; ``done`` of ``total`` steps; extra keys per command) instead of their
progress bars, and their other output is unchanged. A reader takes only the lines that start with
:data:`PREFIX` (:func:`parse`), so it never guesses a fraction from free text. Standard library only
(the renderer and the extension vendor it).
"""
from __future__ import annotations

import json
import os
import sys

#: the environment variable and the value that turn the lines on
ENV = "HOI_PROGRESS"
JSON = "json"
#: every progress line starts with this
PREFIX = "hoi-progress "


def enabled() -> bool:
    """``HOI_PROGRESS=json`` is set."""
    return os.environ.get(ENV, "").strip().lower() == JSON


def emit(stage: str, done: int, total: int, **extra) -> None:
    """Write one progress line to stderr (only when :func:`enabled`)."""
    if not enabled():
        return
    rec = {"stage": str(stage), "done": int(done), "total": int(total), **extra}
    try:
        sys.stderr.write(PREFIX + json.dumps(rec, sort_keys=True, default=str) + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):   # a closed pipe must not stop the job
        pass


def split(line: str) -> tuple[str, str | None]:
    """(text before the progress record, the record's JSON text or None). Another program's partial
    line (no newline yet, e.g. ``\r``-updated) may precede the record on the same line."""
    k = line.find(PREFIX)
    if k < 0:
        return line, None
    return line[:k], line[k + len(PREFIX):].strip()


def parse(line: str) -> dict | None:
    """The record of a progress line (with ``fraction`` = done / total, or None when total is 0), else
    ``None`` for any other line."""
    _before, body = split(line)
    if body is None:
        return None
    try:
        rec = json.loads(body)
    except ValueError:
        return None
    if not isinstance(rec, dict) or not isinstance(rec.get("done"), int) or not isinstance(rec.get("total"), int):
        return None
    total, done = rec["total"], rec["done"]
    rec["fraction"] = min(max(done / total, 0.0), 1.0) if total > 0 else None
    return rec
