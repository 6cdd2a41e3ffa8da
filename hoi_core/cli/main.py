"""Entry point of the ``hoi`` command (also ``python -m hoi_core``).

Each command module in ``COMMAND_MODULES`` has ``register(sub)`` that adds its parsers to the
root sub-parser collection (``sub``) and sets ``func`` on them. Modules import heavy libraries
(torch, bpy, trimesh) inside their command functions, so ``hoi --help`` stays fast.

Several modules may contribute to one command group (``hoi dataset check``, ``hoi dataset sdf``):
they call :func:`group` to get (or create) the group's own sub-parser collection.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from hoi_core import __version__
from hoi_core.errors import HoiError

# One line per command module; add yours here.
COMMAND_MODULES = [
    "hoi_core.cli.hand",
    "hoi_core.cli.scene",
    "hoi_core.cli.plan",
    "hoi_core.cli.doctor",
    "hoi_core.cli.demo",
    "hoi_core.cli.result",
    "hoi_core.cli.objects",
    "hoi_core.cli.grasp",
    "hoi_core.cli.eval",
    "hoi_core.cli.dataset_sdf",
    "hoi_core.cli.render",
    "hoi_core.cli.dataset_check", "hoi_core.cli.dataset_export",
    "hoi_core.cli.dataset_import", "hoi_core.cli.dataset_merge",
    "hoi_core.cli.train", "hoi_core.cli.reconstruct", "hoi_core.cli.eval_models",
    "hoi_core.cli.estimate", "hoi_core.cli.resolver", "hoi_core.cli.prior",
]

_GROUPS_ATTR = "_hoi_groups"


def group(sub: argparse._SubParsersAction, name: str, help: str) -> argparse._SubParsersAction:
    """Return the sub-parser collection of command group ``name`` (``hoi NAME ...``), creating it once."""
    groups = getattr(sub, _GROUPS_ATTR, None)
    if groups is None:
        groups = {}
        setattr(sub, _GROUPS_ATTR, groups)
    if name not in groups:
        p = sub.add_parser(name, help=help, description=help)
        groups[name] = p.add_subparsers(dest=f"{name}_command", metavar="COMMAND", required=True)
    return groups[name]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hoi",
        description="HOI Toolkit: hand-object interaction reconstruction and synthesis.",
    )
    parser.add_argument("--version", action="version", version=f"hoi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    _every_command_has_no_progress(parser)
    return parser


def _every_command_has_no_progress(parser) -> None:
    """One ``--no-progress`` on every command: the ones with their own keep it; the others get it here.
    It turns off every progress bar the command or its children draw (tqdm's ``TQDM_DISABLE``, set by
    :func:`main`); ``HOI_PROGRESS=json`` lines are not bars and stay."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _every_command_has_no_progress(sub)
            return
    if "--no-progress" not in parser._option_string_actions:
        parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _discard_new_runs() -> None:
    """A failed `hoi train ...` leaves no empty --out folder (only when a trainer was imported)."""
    common = sys.modules.get("hoi_core.train.common")
    if common is not None:
        common.discard_new_runs()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "no_progress", False):
        import os
        os.environ["TQDM_DISABLE"] = "1"     # every tqdm bar, in this process and in the ones it starts
    from hoi_core.cli import jsonout
    try:
        with jsonout.guard(args) as emitted:
            rc = args.func(args)
        if not rc and not emitted():
            raise RuntimeError(f"hoi {args.command}: --json given but the command wrote no summary")
    except HoiError as e:
        _discard_new_runs()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _discard_new_runs()
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _broken_pipe()
    except OSError as e:
        # the file system refused (read-only output, disk full, a file where a folder should be): say
        # which path and why, not a traceback; the writers have already removed their temporaries
        _discard_new_runs()
        where = " -> ".join(str(x) for x in (e.filename, e.filename2) if x is not None)
        print(f"error: {where + ': ' if where else ''}{e.strerror or e}", file=sys.stderr)
        return 2
    return int(rc or 0)


def _broken_pipe() -> int:
    """The reader of our stdout went away (`hoi objects list | head`): stop quietly, as Unix tools do;
    point stdout at /dev/null so the interpreter's final flush does not raise again."""
    import os
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 141   # 128 + SIGPIPE, what a shell reports for a tool killed by a broken pipe


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
