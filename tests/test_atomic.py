"""hoi_core.atomic, the one home of atomic outputs: JSON, open-file writers and folders (built beside
their destination and renamed in; nothing left behind on failure; the umask's modes)."""
from __future__ import annotations

import json
import os
import stat

import pytest

from hoi_core import atomic


def _mode(p):
    return stat.S_IMODE(os.stat(p).st_mode)  # umask_022: tests/conftest.py


def test_write_json_and_open_write(tmp_path, umask_022):
    atomic.write_json(tmp_path / "a.json", {"b": 1, "a": [1.5]})
    assert (tmp_path / "a.json").read_text() == json.dumps({"b": 1, "a": [1.5]}, indent=2) + "\n"
    atomic.write_json(tmp_path / "s.json", {"b": 1, "a": 2}, indent=None, sort_keys=True, newline=False)
    assert (tmp_path / "s.json").read_text() == '{"a": 2, "b": 1}'
    with pytest.raises(ValueError):  # strict JSON by default is json's: NaN allowed unless asked
        atomic.write_json(tmp_path / "n.json", float("nan"), allow_nan=False)
    with atomic.open_write(tmp_path / "t.csv", "w", newline="") as f:
        f.write("a,b\r\n")
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\n" and _mode(tmp_path / "t.csv") == 0o644
    with pytest.raises(RuntimeError):
        with atomic.open_write(tmp_path / "t.csv", "w") as f:
            f.write("half")
            raise RuntimeError("disk full")
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\n"  # the old file stays whole
    with pytest.raises(ValueError):
        with atomic.open_write(tmp_path / "r", "r"):
            pass
    assert sorted(os.listdir(tmp_path)) == ["a.json", "s.json", "t.csv"]  # no temporaries


def test_atomic_dir_new_replace_merge_error(tmp_path, umask_022):
    out = tmp_path / "out"
    with atomic.atomic_dir(out) as tmp:
        assert not out.exists() and os.path.dirname(tmp) == str(tmp_path)
        (open(os.path.join(tmp, "a.txt"), "w")).write("1")
    assert (out / "a.txt").read_text() == "1" and _mode(out) == 0o755
    with pytest.raises(FileExistsError):
        with atomic.atomic_dir(out):
            pass
    with atomic.atomic_dir(out, existing="merge") as tmp:
        open(os.path.join(tmp, "b.txt"), "w").write("2")
        os.mkdir(os.path.join(tmp, "sub"))
    assert sorted(os.listdir(out)) == ["a.txt", "b.txt", "sub"]
    with atomic.atomic_dir(out, existing="replace") as tmp:
        open(os.path.join(tmp, "c.txt"), "w").write("3")
    assert sorted(os.listdir(out)) == ["c.txt"]
    assert sorted(os.listdir(tmp_path)) == ["out"]  # the old folder and the temporaries are gone


def test_atomic_dir_failure_leaves_the_old_folder_and_nothing_else(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    for existing in ("replace", "merge"):
        with pytest.raises(RuntimeError):
            with atomic.atomic_dir(out, existing=existing) as tmp:
                open(os.path.join(tmp, "new.txt"), "w").write("half")
                raise RuntimeError("killed")
        assert sorted(os.listdir(out)) == ["keep.txt"] and sorted(os.listdir(tmp_path)) == ["out"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        with atomic.atomic_dir(tmp_path / "file", existing="merge"):
            raise AssertionError("the block must not run")
    with pytest.raises(ValueError):
        with atomic.atomic_dir(out, existing="overwrite"):
            pass
    assert sorted(os.listdir(tmp_path)) == ["file", "out"]


def test_staging_dir_and_move_into(tmp_path):
    dst = tmp_path / "dst"
    dst.mkdir()
    (dst / "old").mkdir()
    (dst / "old" / "x").write_text("x")
    with atomic.staging_dir(tmp_path, ".stage-") as tmp:
        for n in ("old", "scene.json", "z.bin"):
            p = os.path.join(tmp, n)
            os.mkdir(p) if n == "old" else open(p, "w").write(n)
        written = atomic.move_into(tmp, dst, rename={"scene.json": "frame.json"})
        open(os.path.join(tmp, "left.txt"), "w").write("stays in the stage")
    assert [os.path.basename(p) for p in written] == ["old", "z.bin", "frame.json"]  # renamed ones last
    assert sorted(os.listdir(dst)) == ["frame.json", "old", "z.bin"] and os.listdir(dst / "old") == []
    assert sorted(os.listdir(tmp_path)) == ["dst"]  # the stage is removed with what was left in it


def test_commit_dir_and_swap_dir(tmp_path):
    a = atomic.temp_dir(tmp_path, ".a-")
    open(os.path.join(a, "x"), "w").write("1")
    atomic.commit_dir(a, tmp_path / "out")
    b = atomic.temp_dir(tmp_path, ".b-")
    with pytest.raises(FileExistsError, match="frame folder already exists"):
        atomic.commit_dir(b, tmp_path / "out", what="frame folder")
    open(os.path.join(b, "y"), "w").write("2")
    atomic.swap_dir(b, tmp_path / "out")
    assert os.listdir(tmp_path / "out") == ["y"] and sorted(os.listdir(tmp_path)) == ["out"]
