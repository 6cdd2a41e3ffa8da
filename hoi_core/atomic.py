"""Atomic file and folder outputs, with the permissions the user's umask asks for.

Standard library only (the Blender extension and the renderer vendor modules that use it).

Every output goes to a temporary name in its destination folder and is renamed into place when
complete (``os.replace``), so a reader sees the whole file or none, and a failure leaves nothing
behind. ``tempfile.mkstemp`` / ``mkdtemp`` create 0600 files and 0700 folders whatever the umask;
the renamed result would keep those modes (field report: "outputs are written 0600/0700 whatever
the umask"), so the temporaries are given the modes ``open`` / ``os.makedirs`` would have used
(0666 / 0777 less the umask) before the rename.

This module is the one home of that dance (field report D9; tests/test_one_copy.py fails on an
``os.replace`` elsewhere):

- files: :func:`write_bytes`, :func:`write_text`, :func:`write_json`, :func:`write_with` (a writer
  given the temporary path) and :func:`open_write` (``with open_write(p, "w") as f:``);
- folders: :func:`atomic_dir` (build a folder beside its destination, then rename it into place,
  replacing or merging into an existing one), :func:`staging_dir` and :func:`move_into` (stage
  files in a temporary folder, then move them into an existing folder), :func:`temp_dir` and
  :func:`commit_dir` / :func:`swap_dir` (a temporary folder filled elsewhere, renamed into place,
  refusing or replacing an existing one);
- :func:`append_line` (one JSON line, atomic with respect to other appenders).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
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


def _temp_beside(path: str) -> str:
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    os.close(fd)
    return tmp


def _commit(tmp: str, path: str, fsync: bool) -> None:
    if fsync:
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
    os.chmod(tmp, file_mode())
    os.replace(tmp, path)


def _discard(tmp: str) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def write_with(path, write_fn, fsync: bool = True) -> None:
    """Call ``write_fn(tmp_path)`` to write a temporary file beside ``path``, then move it into
    place with the umask's mode; the temporary is removed if anything fails. The temporary's name
    ends in ``.tmp``: a writer that picks its format from the file name must be told the format."""
    path = os.fspath(path)
    tmp = _temp_beside(path)
    try:
        write_fn(tmp)
        _commit(tmp, path, fsync)
    except BaseException:
        _discard(tmp)
        raise


@contextlib.contextmanager
def open_write(path, mode: str = "wb", fsync: bool = True, **open_kw):
    """``with open_write(path, "w") as f: ...``: ``f`` is a temporary file beside ``path``, moved
    into place (umask's mode) when the block ends without an error, removed when it raises."""
    if not any(c in mode for c in "wx") or "+" in mode:
        raise ValueError(f"open_write: mode must be a write mode ('w', 'wb', ...), got {mode!r}")
    path = os.fspath(path)
    tmp = _temp_beside(path)
    try:
        with open(tmp, mode.replace("x", "w"), **open_kw) as f:
            yield f
        _commit(tmp, path, fsync)
    except BaseException:
        _discard(tmp)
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


def write_json(path, obj, indent: int | None = 2, sort_keys: bool = False, newline: bool = True,
               fsync: bool = True, **dumps_kw) -> None:
    """Write ``json.dumps(obj, indent=indent, sort_keys=sort_keys, **dumps_kw)`` (plus a final newline
    unless ``newline=False``) to ``path`` atomically (UTF-8)."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, **dumps_kw)
    write_text(path, text + "\n" if newline else text, fsync=fsync)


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


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.unlink(path)


def move_into(src_dir, dst_dir, rename: dict | None = None) -> list[str]:
    """Move every entry of ``src_dir`` into the existing folder ``dst_dir`` (sorted; ``os.replace``,
    so each file appears whole). An entry named in ``rename`` goes under its new name, and after
    all the others (a scene file that names the rest appears only once they are in place). A folder
    already at a destination name is removed first (a file is simply replaced). Returns the paths
    written, in order."""
    src_dir, dst_dir, rename = os.fspath(src_dir), os.fspath(dst_dir), rename or {}
    out = []
    for name in sorted(os.listdir(src_dir), key=lambda n: (n in rename, n)):
        src, dst = os.path.join(src_dir, name), os.path.join(dst_dir, rename.get(name, name))
        if os.path.isdir(dst) and not os.path.islink(dst):
            shutil.rmtree(dst)
        os.replace(src, dst)
        out.append(dst)
    return out


@contextlib.contextmanager
def staging_dir(parent, prefix: str):
    """``with staging_dir(parent, ".x-") as tmp:``: a temporary folder inside ``parent`` (umask's
    mode) to write into and move from (:func:`move_into`); removed, with whatever is left in it,
    when the block ends, whether it succeeded or not."""
    tmp = temp_dir(parent, prefix)
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def commit_dir(tmp, path, what: str = "folder") -> None:
    """Rename the complete temporary folder ``tmp`` (from :func:`temp_dir`, on the same file
    system) to ``path``, which must not exist yet (:class:`FileExistsError` naming ``what``)."""
    if os.path.lexists(path):
        raise FileExistsError(f"{what} already exists: {os.fspath(path)}")
    os.replace(tmp, path)


def swap_dir(tmp, path, old_prefix: str | None = None) -> None:
    """Rename the complete temporary folder ``tmp`` to ``path``; a folder already at ``path`` is
    first moved aside (to ``old_prefix`` + random beside it, default ``.<name>.old-``), put back if
    the rename fails, and deleted only once the new folder is in place."""
    path = os.path.abspath(os.fspath(path))
    parent, name = os.path.split(path)
    if not os.path.lexists(path):
        os.replace(tmp, path)
        return
    old = tempfile.mkdtemp(prefix=old_prefix if old_prefix is not None else f".{name}.old-", dir=parent)
    os.rmdir(old)
    os.replace(path, old)
    try:
        os.replace(tmp, path)
    except BaseException:
        os.replace(old, path)  # put the old folder back
        raise
    try:
        _remove(old)
    except OSError:  # the new folder is in place; a leftover old one is only clutter
        pass


EXISTING = ("error", "replace", "merge")


@contextlib.contextmanager
def atomic_dir(path, existing: str = "error", prefix: str | None = None):
    """``with atomic_dir(out) as tmp:``: fill ``tmp``, a temporary folder beside ``path``; when the
    block ends without an error it is renamed to ``path``, and when it raises it is removed, so
    ``path`` is never seen half-built. Temporaries are named ``prefix`` + random (default
    ``.<name>.tmp-``), so a killed run's leftovers can be found. An existing ``path``:

    - ``existing="error"``: :class:`FileExistsError` (checked before the block runs and again at the end);
    - ``"replace"``: the old folder is swapped out and deleted only once the new one is in place;
    - ``"merge"``: the new entries are moved into it (:func:`move_into`), replacing same-named ones.

    A ``path`` that exists but is not a folder raises :class:`NotADirectoryError` before the block.
    """
    if existing not in EXISTING:
        raise ValueError(f"atomic_dir: existing must be one of {EXISTING}, got {existing!r}")
    path = os.path.abspath(os.fspath(path))
    parent, name = os.path.split(path)

    def check():
        if os.path.lexists(path) and not os.path.isdir(path):
            raise NotADirectoryError(f"{path}: exists and is not a folder")
        if existing == "error" and os.path.lexists(path):
            raise FileExistsError(f"{path}: already exists")

    check()
    prefix = prefix if prefix is not None else f".{name}.tmp-"
    with staging_dir(parent, prefix) as tmp:
        yield tmp
        check()
        if not os.path.lexists(path):
            commit_dir(tmp, path)
        elif existing == "merge":
            move_into(tmp, path)
        else:  # replace: the old folder aside, the new one in, then the old one deleted
            swap_dir(tmp, path, old_prefix=prefix + "old-")  # a leftover looks like the temporary
