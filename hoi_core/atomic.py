"""Atomic file and folder outputs, with the permissions the user's umask asks for.

Standard library only (the Blender extension and the renderer vendor modules that use it).

Every output goes to a temporary name in its destination folder and is renamed into place when
complete (``os.replace``), so a reader sees the whole file or none, and a failure leaves nothing
behind. ``tempfile.mkstemp`` / ``mkdtemp`` create 0600 files and 0700 folders whatever the umask;
the renamed result would keep those modes (field report: "outputs are written 0600/0700 whatever
the umask"), so the temporaries are given the modes ``open`` / ``os.makedirs`` would have used
(0666 / 0777 less the umask) before the rename.
"""
from __future__ import annotations

import json
import os
import tempfile


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: 0666 less the umask."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """The mode ``os.makedirs`` gives a new folder: 0777 less the umask."""
    return 0o777 & ~_umask()


def write_with(path, write_fn, fsync: bool = True) -> None:
    """Call ``write_fn(tmp_path)`` to write a temporary file beside ``path``, then move it into
    place with the umask's mode; the temporary is removed if anything fails."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    os.close(fd)
    try:
        write_fn(tmp)
        if fsync:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_bytes(path, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically."""
    def w(tmp):
        with open(tmp, "wb") as f:
            f.write(data)
    write_with(path, w, fsync)


def write_text(path, text: str, encoding: str = "utf-8", fsync: bool = True) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode(encoding), fsync)


def temp_dir(parent, prefix: str) -> str:
    """A new temporary folder inside ``parent`` (created if needed) with the umask's folder mode,
    to be filled and then renamed into place by the caller."""
    parent = os.fspath(parent)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=prefix, dir=parent)
    os.chmod(tmp, dir_mode())
    return tmp


def append_line(path, obj) -> None:
    """Append ``obj`` as one JSON line with a single write (atomic w.r.t. other appenders, so lines of
    parallel shards and workers never interleave) and fsync. A file whose last line was torn (a crash,
    a full disk) gets a newline first, so the torn line stays one bad line (skipped by every reader)
    instead of swallowing this one."""
    line = (json.dumps(obj, sort_keys=True, allow_nan=False) + "\n").encode("utf-8")
    fd = os.open(os.fspath(path), os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        end = os.lseek(fd, 0, os.SEEK_END)
        if end > 0 and os.pread(fd, 1, end - 1) != b"\n":
            line = b"\n" + line
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)
