"""File-system refusals at an output path are one clear error line (exit 2), never a traceback, and
nothing is left behind (issue 17, reliability item 7). Root ignores permissions, so the refusal used here
is a file where a folder should be (ENOTDIR), which every user hits the same way."""
from __future__ import annotations

import pytest

from hoi_core.cli.main import main


@pytest.mark.parametrize("argv", [
    ["objects", "sample", "--category", "mug", "--out", "{f}/objs"],
    ["hand", "export", "--out", "{f}/sub/hand.ply"],
    ["scene", "sample", "--seed", "0", "--cameras", "1", "--width", "32", "--height", "32",
     "--out", "{f}/s/scene.json"],
])
def test_output_under_a_file(tmp_path, capsys, argv):
    f = tmp_path / "a_file"
    f.write_text("x")
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = main([a.format(f=f) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and err.startswith("error: ") and str(f) in err
    assert "Not a directory" in err or "not a folder" in err.lower() or "exists" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before     # no temporary left beside it
    assert f.read_text() == "x"


def test_oserror_is_reported_with_its_path(monkeypatch, capsys, tmp_path):
    """The CLI's last line of defence: an OSError from any command names the path and the reason."""
    from hoi_core.cli import main as M

    def refuse(args):
        raise OSError(28, "No space left on device", str(tmp_path / "out.ply"))
    parser = M.build_parser()
    args = parser.parse_args(["objects", "list"])
    monkeypatch.setattr(M, "build_parser", lambda: _Fixed(parser, args, refuse))
    assert M.main(["objects", "list"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: {tmp_path / 'out.ply'}: No space left on device"


class _Fixed:
    def __init__(self, parser, args, func):
        self.parser, self.args = parser, args
        args.func = func

    def parse_args(self, argv=None):
        return self.args
