"""One meaning per option name across the CLI (issue 17, field report D17): ``--views`` chooses
views (``hoi reconstruct --views 0,2,5``); view counts are ``--view-counts``; camera counts are
``--cameras``. The old spellings of renamed options keep working, say so on stderr, and are hidden."""
from __future__ import annotations

import argparse

import pytest

from hoi_core.cli.args import positive_int, renamed_option
from hoi_core.cli.main import build_parser


def _commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, prefix + (name,))
    yield prefix, parser


def _visible(parser, option):
    return [a for a in parser._actions if option in a.option_strings and a.help != argparse.SUPPRESS]


def test_views_means_a_view_selection_everywhere():
    seen = {}
    for cmd, p in _commands(build_parser()):
        for opt in ("--views", "--view-counts", "--cameras"):
            if _visible(p, opt):
                seen.setdefault(opt, []).append(" ".join(cmd))
    assert seen["--views"] == ["reconstruct"], seen["--views"]
    assert set(seen["--view-counts"]) == {"eval multiview", "eval ihoi"}
    assert {"scene sample", "dataset hull-bank"} <= set(seen["--cameras"])


def test_renamed_option_alias(capsys):
    p = argparse.ArgumentParser(prog="hoi test")
    renamed_option(p, "--cameras", "--views", type=positive_int, default=None)
    assert p.parse_args([]).cameras is None
    assert p.parse_args(["--cameras", "3"]).cameras == 3
    assert "deprecated" not in capsys.readouterr().err
    assert p.parse_args(["--views", "4"]).cameras == 4          # the type applies to the old spelling too
    err = capsys.readouterr().err
    assert "--views is deprecated in `hoi test`: use --cameras" in err
    assert "--views" not in p.format_help()
    with pytest.raises(SystemExit):
        p.parse_args(["--views", "0"])                          # still validated: at least 1


def test_old_spellings_reach_the_commands(capsys):
    p = build_parser()
    a = p.parse_args(["scene", "sample", "--views", "2", "--out", "s.json"])
    assert a.cameras == 2
    a = p.parse_args(["eval", "multiview", "--dataset", "d", "--out", "o", "--views", "1,2"])
    assert a.view_counts == "1,2"
    a = p.parse_args(["eval", "ihoi", "--dataset", "d", "--out", "o"])
    assert a.view_counts == "1"
    a = p.parse_args(["dataset", "hull-bank", "--templates", "t", "--out", "o", "--n", "1", "--views", "2,3"])
    assert a.cameras == "2,3"
    assert capsys.readouterr().err.count("is deprecated") == 3


def test_every_command_takes_no_progress(monkeypatch):
    """One --no-progress everywhere (issue 17): it turns off tqdm's bars in this process and its children."""
    import os
    import subprocess
    import sys

    for cmd, p in _commands(build_parser()):
        if cmd and not any(isinstance(a, argparse._SubParsersAction) for a in p._actions):
            assert "--no-progress" in p._option_string_actions, " ".join(cmd)
    from hoi_core.cli.main import main
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    assert main(["objects", "list", "--no-progress"]) == 0
    assert os.environ.get("TQDM_DISABLE") == "1"
    # what the variable does to a bar drawn by a child process (e.g. the renderer)
    code = "import tqdm\nfor _ in tqdm.tqdm(range(3), mininterval=0): pass"
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ)).stderr
    assert "3/3" not in err
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"}
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env).stderr
    assert "3/3" in err
