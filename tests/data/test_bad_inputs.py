"""Issue 17 (hardening): the field report's bad dataset inputs, replayed on a copy of a rendered dataset.

- one torn or bad index.jsonl line: every reader skips it with a warning, `hoi dataset check` reports
  it as `bad-index` (exit 1, no traceback);
- broken meshes/*.ply: `hoi dataset check` reports them (`bad-mesh`, `empty-mesh`, `nan`, `bad-faces`);
  `hoi result from-frame` and `hoi dataset sdf` fail with a named error / count one failed frame;
- a camera.json without width: an InputError naming the file and key;
- rgb.png with ≥ 1 % exact magenta (Cycles' missing-texture colour): `missing-texture`.
"""
from __future__ import annotations

import json
import logging
import os
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from hoi_core import result as R
from hoi_core.cli.main import main
from hoi_core.data import format as fmt
from hoi_core.data.check import check_dataset
from hoi_core.data.reader import Dataset
from hoi_core.errors import InputError
from render_jobs import job, writer

F0 = "frames/000000"


@pytest.fixture
def ds(dataset_dir, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(dataset_dir, root)
    return root


# ------------------------------------------------------------------------------------ index.jsonl
BAD_LINES = {
    "torn-last-line": b'{"id": "0000',                   # printf '{"id": "0000' >> index.jsonl (no newline)
    "json-array": b"[1,2]\n",
    "no-id": b'{"split": "train"}\n',
    "not-utf8": b"\xff\xfe\x00garbage\n",
    "path-id": b'{"id": "../../etc", "split": "train"}\n',
}


@pytest.mark.parametrize("line", list(BAD_LINES.values()), ids=list(BAD_LINES))
def test_a_bad_index_line_is_skipped_and_reported_everywhere(ds, line, capsys, caplog):
    with open(ds / fmt.INDEX, "ab") as f:
        f.write(line)
    where = f"{fmt.INDEX}:3"
    # hoi dataset check: a problem with a code, exit 1, no crash, the two good frames still counted
    problems = check_dataset(ds)
    assert [(p.code, p.where) for p in problems] == [("bad-index", where)], [str(p) for p in problems]
    assert main(["dataset", "check", str(ds)]) == 1
    out = capsys.readouterr().out
    assert f"bad-index: {where}:" in out and "2 frame(s), 1 problem(s)" in out
    assert main(["dataset", "check", str(ds), "--json"]) == 1     # one JSON object for scripts
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 2 and doc["valid"] is False and [(p["code"], p["where"]) for p in doc["problems"]] == \
        [("bad-index", where)]
    # the documented reader, the trainers' list and the renderer's resume: skip it, warn with file:line
    caplog.set_level(logging.WARNING, logger="hoi.data")
    assert Dataset(ds).ids == ["000000", "000001"] and Dataset(ds).split("val") == ["000001"]
    from hoi_core.data.frames import list_frames

    assert [p.name for p in list_frames(ds)] == ["000000", "000001"]
    assert [p.name for p in list_frames(ds, "train")] == ["000000"]
    assert [e["id"] for e in job.read_index(str(ds))] == ["000000", "000001"]
    msgs = [r.getMessage() for r in caplog.records if r.name == "hoi.data"]
    assert msgs and all(f"{ds / fmt.INDEX}: line 3: " in m and "skipped" in m for m in msgs), msgs


def test_a_frame_appended_after_a_torn_line_is_still_found(ds):
    """The renderer appends after a torn line (no newline): it starts a new line first, so the torn
    line stays one bad line and the appended frame is read."""
    with open(ds / fmt.INDEX, "ab") as f:
        f.write(b'{"id": "0000')
    writer.append_line(str(ds / fmt.INDEX), {"id": "000002", "split": "val"})
    entries, issues = fmt.parse_index(ds / fmt.INDEX)
    assert [e["id"] for e in entries] == ["000000", "000001", "000002"]
    assert [(i.line, i.code) for i in issues] == [(3, "bad-index")]
    writer.append_line(str(ds / fmt.INDEX), {"id": "000003", "split": "val"})   # no extra blank lines
    assert (ds / fmt.INDEX).read_bytes().count(b"\n") == 5


def test_repeated_ids_one_rule(ds, caplog):
    with open(ds / fmt.INDEX, "rb") as f:
        first = f.readline()
    with open(ds / fmt.INDEX, "ab") as f:
        f.write(first)
    from hoi_core.data.frames import list_frames

    caplog.set_level(logging.WARNING, logger="hoi.data")
    assert len(list_frames(ds)) == len(Dataset(ds)) == 2            # the trainers listed 000000 twice
    assert any("frame 000000 listed again (first on line 1)" in r.getMessage() for r in caplog.records)
    assert [p.code for p in check_dataset(ds)] == ["duplicate-frame"]


# ------------------------------------------------------------------------------------ meshes/*.ply
def _rewrite(ds, part, fn):
    p = ds / F0 / "meshes" / f"{part}.ply"
    p.write_bytes(fn(p.read_bytes()))


def _remesh(ds, part, fn):
    p = ds / F0 / "meshes" / f"{part}.ply"
    m = R.read_ply(p)
    v, f = fn(m.vertices.copy(), m.faces.astype(np.int64))
    writer.write_ply(str(p), v, f)


def _count_abc(b):
    return re.sub(rb"element vertex \d+", b"element vertex abc", b, count=1)


def _nan(v, f):
    v[5] = np.nan
    return v, f


def _far_face(v, f):
    f[0, 1] = len(v) + 7
    return v, f


def _truncate_s_50000(ds):
    """The report's `truncate -s 50000 .../hand.ply`: shorter meshes are cut, these tiny ones padded."""
    p = ds / F0 / "meshes" / "hand.ply"
    assert p.stat().st_size < 50000
    os.truncate(p, 50000)


MESH_CASES = [   # (code, corrupt, what the message says)
    ("bad-mesh", _truncate_s_50000, "hand.ply: 43683 bytes after the last element"),
    ("bad-mesh", lambda ds: _rewrite(ds, "hand", lambda b: b[: len(b) // 2]), "hand.ply: truncated"),
    ("bad-mesh", lambda ds: _rewrite(ds, "object", lambda b: b.replace(b"property float x", b"property float128 x")),
     "object.ply: header line"),
    ("bad-mesh", lambda ds: _rewrite(ds, "object", _count_abc),
     "is not a non-negative integer"),
    ("bad-mesh", lambda ds: _rewrite(ds, "hand", lambda b: b""), "hand.ply: not a PLY file"),
    ("nan", lambda ds: _remesh(ds, "hand", _nan), "hand.ply: 1 of"),
    ("empty-mesh", lambda ds: _remesh(ds, "object", lambda v, f: (v[:0], f[:0])), "object.ply: 0 vertices, 0 faces"),
    ("bad-faces", lambda ds: _remesh(ds, "object", _far_face), "object.ply: 1 of"),
]


@pytest.mark.parametrize("code,corrupt,message", MESH_CASES, ids=[f"{c}-{i}" for i, (c, _, _) in enumerate(MESH_CASES)])
def test_broken_meshes_are_named_problems(ds, code, corrupt, message, capsys):
    """Field report item 3: these all passed `hoi dataset check` as valid."""
    corrupt(ds)
    problems = check_dataset(ds)
    assert [p.code for p in problems] == [code], [str(p) for p in problems]
    assert problems[0].where == F0 and message in problems[0].message
    assert main(["dataset", "check", str(ds)]) == 1
    assert f"{code}: {F0}: " in capsys.readouterr().out
    fr = Dataset(ds)[0]
    part = "hand" if "hand.ply" in message else "object"
    if "after the last element" in message:                    # readers ignore padding after the data
        assert len(getattr(fr, f"{part}_mesh")()[0]) > 0
        return
    with pytest.raises(InputError, match=f"{part}.ply"):       # the reader: a named InputError
        getattr(fr, f"{part}_mesh")()


# ------------------------------------------------------------------- from-frame, dataset sdf, camera
@pytest.mark.parametrize("corrupt,message", [
    (lambda b: b.replace(b"property float x", b"property float128 x"), "unknown property type 'float128'"),
    (_count_abc, "count 'abc' is not a non-negative integer"),
], ids=["float128", "count-abc"])
def test_from_frame_names_the_bad_ply(ds, tmp_path, corrupt, message, capsys):
    """Field report item 10: KeyError: 'float128' / ValueError: invalid literal for int()."""
    _rewrite(ds, "object", corrupt)
    with pytest.raises(InputError, match=f"object.ply: header line .*{message}"):
        R.from_frame(ds / F0)
    assert main(["result", "from-frame", str(ds / F0), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "object.ply" in err and "Traceback" not in err


@pytest.mark.parametrize("key", ["width", "height"])
def test_from_frame_camera_without_size_names_file_and_key(ds, tmp_path, key, capsys):
    cam_path = ds / F0 / "views" / "01" / "camera.json"
    cam = json.loads(cam_path.read_text())
    del cam[key]
    cam_path.write_text(json.dumps(cam))
    with pytest.raises(InputError, match=rf"views/01/camera.json: {key}: missing"):
        R.from_frame(ds / F0)
    assert main(["result", "from-frame", str(ds / F0), "--out", str(tmp_path / "r")]) == 2
    assert f"camera.json: {key}: missing" in capsys.readouterr().err
    cam[key] = "wide"
    cam_path.write_text(json.dumps(cam))
    with pytest.raises(InputError, match=f"{key}: expected a positive integer"):
        R.from_frame(ds / F0)


def test_dataset_sdf_counts_one_bad_ply_as_one_failed_frame(ds, capsys):
    """Field report item 10: `hoi dataset sdf` aborted the whole job on trimesh's KeyError: 'float128'."""
    _rewrite(ds, "object", lambda b: b.replace(b"property float x", b"property float128 x"))
    assert main(["dataset", "sdf", str(ds), "--res", "16"]) == 1
    cap = capsys.readouterr()
    assert "1 written" in cap.out and "1 failed (of 2 frames)" in cap.out
    assert "failed 000000:" in cap.err and "float128" in cap.err
    assert (ds / "frames" / "000001" / "sdf_16.npz").is_file()
    assert not (ds / F0 / "sdf_16.npz").exists()


# ------------------------------------------------------------------------------- missing textures
def _paint_magenta(ds, n_px):
    p = ds / F0 / "views" / "00" / "rgb.png"
    a = np.array(Image.open(p).convert("RGB"))
    flat = a.reshape(-1, 3)
    flat[:n_px] = (255, 0, 255)
    writer.write_png(str(p), a, srgb=True)
    return a.shape[0] * a.shape[1]


def test_magenta_views_are_missing_texture(ds, capsys):
    """Field report item 1: 46 % magenta pixels (textures that failed to load) were 'valid'."""
    total = _paint_magenta(ds, 0)
    _paint_magenta(ds, int(np.ceil(0.01 * total)))                 # exactly the 1 % threshold
    problems = check_dataset(ds)
    assert [(p.code, p.where) for p in problems] == [("missing-texture", f"{F0}/views/00")], [str(p) for p in problems]
    assert "exact magenta (255, 0, 255)" in problems[0].message
    assert main(["dataset", "check", str(ds)]) == 1
    assert "missing-texture" in capsys.readouterr().out


def test_a_few_magenta_pixels_are_not_a_problem(ds):
    total = _paint_magenta(ds, 0)
    _paint_magenta(ds, int(0.01 * total) - 3)
    assert check_dataset(ds) == []
