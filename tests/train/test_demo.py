"""`hoi demo`, the main job, end to end with a tiny SVHO model trained by the real trainers
(conftest.py's `trained` fixture) and the shipped image-only and iHOI models: plan + render 8 views,
ground truth, reconstruct from 1/2/4/8 views, evaluate, contact sheet, .blend through the add-on."""
from __future__ import annotations

import json
import math

import pytest
from PIL import Image

from hoi_core.cli.main import main
from hoi_core.result import read_result


@pytest.mark.slow
def test_demo_end_to_end(trained, tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--checkpoint", str(trained["svho"]), "--size", "128", "--seed", "5",
               "--json"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1                                   # --json: stdout holds only the summary
    summary = json.loads(lines[0])
    assert summary["out"] == str(out) and summary["outputs"]["metrics.json"] == str(out / "metrics.json")
    frame = out / "dataset" / "frames" / "000000"
    scene = json.loads((frame / "scene.json").read_text())
    assert scene["object"]["category"] == "mug"  # an unseen category by default
    assert len(list((frame / "views").iterdir())) == 8
    gt = read_result(out / "results" / "ground_truth")
    assert gt.hand is not None and gt.object is not None

    metrics = json.loads((out / "metrics.json").read_text())
    rows = metrics["rows"]
    assert [(r["method"], r["views"], r["alignment"]) for r in summary["rows"]] == [
        (r["method"], r["views"], r["alignment"]) for r in rows]
    assert [(r["method"], r["views"], r["alignment"]) for r in rows] == [
        (m, n, a) for n in (1, 2, 4, 8) for m in ("image-only", "ihoi", "svho") for a in ("hand-frame", "gf")]
    # the image-only route finds the hand and fits it in at least the multi-view rows
    assert all("mpjpe_mm" in r["hand"] for r in rows if r["method"] == "image-only" and r["views"] > 1)
    for r in rows:
        rec_dir = out / "results" / f"{r['method'].replace('-', '_')}_{r['views']}views"
        for part in ("hand", "object"):
            m = r[part]
            if m["failed"]:  # a failure is reported as such, never a number
                assert m.get("chamfer_cm2") is None
            else:
                assert rec_dir.is_dir()
                assert math.isfinite(m["chamfer_cm2"]) and m["chamfer_cm2"] >= 0
                assert all(0.0 <= v <= 1.0 for v in m["fscore"].values())
    table = (out / "metrics.md").read_text()
    assert table.count("\n") == 2 + len(rows)

    sheet = Image.open(out / "contact_sheet.png")
    previews = json.loads((out / "previews" / "previews.json").read_text())
    assert "ground truth" in previews
    assert sheet.size == (192 * 8, 4 * (192 + 18))  # views; GT + image-only; GT + iHOI; GT + SVHO
    ihoi = read_result(out / "results" / "ihoi_1views")
    assert ihoi.source["method"] == "ihoi" and ihoi.source["views_used"] == "00"
    blend = (out / "demo.blend").read_bytes()
    if blend[:4] == b"\x28\xb5\x2f\xfd":  # Blender 5 saves zstd-compressed .blend files
        import zstandard

        blend = zstandard.ZstdDecompressor().stream_reader(blend).read(16)
    assert blend[:7] == b"BLENDER"


def test_demo_bad_arguments(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--category", "teapot"]) == 2
    assert "--category 'teapot'" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "d"), "--checkpoint", str(tmp_path / "none.safetensors")]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # nothing written for bad input
