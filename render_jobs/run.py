"""Blender entry point: ``blender -b -P render_jobs/run.py -- DIR [--shard i/n] [--device ...]``.

Puts the repository root on ``sys.path`` (Blender's Python does not know the project), then runs
the same code as ``python -m render_jobs``, so both give identical datasets.
"""
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from render_jobs.job import main  # noqa: E402


def _args_after_dashes(argv):
    return argv[argv.index("--") + 1:] if "--" in argv else []


if __name__ == "__main__":
    rc = main(_args_after_dashes(sys.argv))
    sys.stdout.flush()
    # Blender ignores a script's return value; exit explicitly so batch tools see failures.
    os._exit(rc) if rc else None
