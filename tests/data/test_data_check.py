"""hoi dataset check: a valid dataset passes; each corruption gives its named error."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hoi_core.cli.main import main
from hoi_core.data.check import check_dataset
from render_jobs import exr, writer


def test_valid_dataset_has_no_problems(dataset_dir, capsys):
    assert check_dataset(dataset_dir) == []
    assert main(["dataset", "check", str(dataset_dir)]) == 0
    assert "valid" in capsys.readouterr().out


V = "frames/000000/views/00"


def _nan_depth(root):
    p = root / V / "depth.exr"
    d = exr.read_channels(p)["Z"]
    d[3, 4] = np.nan
    exr.write(p, {"Z": d})


def _bad_label(root):
    from PIL import Image
    m = np.array(Image.open(root / V / "mask.png"))
    m[0, 0] = 9
    writer.write_png(str(root / V / "mask.png"), m)


def _small_rgb(root):
    writer.write_png(str(root / V / "rgb.png"), np.zeros((10, 10, 3), np.uint8))


def _bad_K(root):
    p = root / V / "camera.json"
    c = json.loads(p.read_text())
    c["K"][0][0] *= 1.1
    p.write_text(json.dumps(c))


def _rotated_cTw(root):
    p = root / V / "camera.json"
    c = json.loads(p.read_text())
    c["cTw"][0] = [2.0 * x for x in c["cTw"][0][:3]] + [c["cTw"][0][3]]  # not a rotation any more
    p.write_text(json.dumps(c))


def _depth_leak(root):
    from PIL import Image
    p = root / V / "depth.exr"
    m = np.array(Image.open(root / V / "mask.png"))
    d = exr.read_channels(p)["Z"]
    d[m == 0] = 5.0
    exr.write(p, {"Z": d})


def _short_normals(root):
    p = root / V / "normal.exr"
    n = exr.read_channels(p)
    exr.write(p, {k: v * 0.5 for k, v in n.items()})


def _dup_index(root):
    with open(root / "index.jsonl") as f:
        first = f.readline()
    with open(root / "index.jsonl", "a") as f:
        f.write(first)


CASES = [
    ("missing-file", lambda r: (r / V / "depth.exr").unlink()),
    ("nan", _nan_depth),
    ("bad-label", _bad_label),
    ("wrong-shape", _small_rgb),
    ("camera-inconsistent", _bad_K),
    ("camera-inconsistent", _rotated_cTw),
    ("depth-mask-mismatch", _depth_leak),
    ("not-unit-normal", _short_normals),
    ("duplicate-frame", _dup_index),
    ("missing-frame", lambda r: shutil.rmtree(r / "frames" / "000001")),
    ("unindexed-frame", lambda r: shutil.copytree(r / "frames" / "000001", r / "frames" / "000777")),
    ("view-count", lambda r: shutil.rmtree(r / "frames" / "000000" / "views" / "01")),
    ("bad-json", lambda r: (r / "frames" / "000000" / "annotations.json").write_text("{oops")),
    ("version", lambda r: (r / "dataset.json").write_text(json.dumps({"format": "hoi-dataset", "version": 99}))),
]


@pytest.mark.parametrize("code,corrupt", CASES, ids=[f"{c}-{i}" for i, (c, _) in enumerate(CASES)])
def test_corruption_is_a_named_error(dataset_dir, tmp_path, code, corrupt, capsys):
    root = tmp_path / "ds"
    shutil.copytree(dataset_dir, root)
    corrupt(root)
    problems = check_dataset(root)
    assert code in {p.code for p in problems}, [str(p) for p in problems]
    assert main(["dataset", "check", str(root)]) == 1
    assert code in capsys.readouterr().out


def test_not_a_dataset_is_a_user_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hoi_core", "dataset", "check", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not-a-dataset" in r.stderr and "Traceback" not in r.stderr
