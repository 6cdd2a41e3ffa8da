"""Trainers (resumable, seeded), `hoi reconstruct` → Result folder, `hoi eval ae` / `hoi eval multiview`,
all on the analytic fake dataset of conftest.py through the real CLI entry point."""
from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hoi_core.cli import main as cli_main
from hoi_core.errors import InputError
from hoi_core.models.checkpoint import read_header
from hoi_core.models.svho import SVHO
from hoi_core.train.ae import train_ae

MINE = ["hoi_core.cli.train", "hoi_core.cli.reconstruct", "hoi_core.cli.eval_models"]


@pytest.fixture
def hoi(monkeypatch):
    """Run the real `hoi` main() with this helper's command modules."""
    monkeypatch.setattr(cli_main, "COMMAND_MODULES", MINE)

    def run(*argv):
        return cli_main.main([str(a) for a in argv])
    return run


def test_ae_training_logs_checkpoints_and_resumes_exactly(fake_dataset, tmp_path):
    kw = dict(preset="tiny", batch=2, lr=3e-3, seed=5, split="all", ckpt_every=4, log_every=2,
              device="cpu", quiet=True, overrides={"n_query": 512})
    train_ae(fake_dataset, "object", tmp_path / "a", steps=8, **kw)
    train_ae(fake_dataset, "object", tmp_path / "b", steps=4, **kw)
    with pytest.raises(InputError, match="pass --resume"):
        train_ae(fake_dataset, "object", tmp_path / "b", steps=8, **kw)
    train_ae(fake_dataset, "object", tmp_path / "b", steps=8, resume=True, **kw)
    a = load_file(str(tmp_path / "a" / "model.safetensors"))
    b = load_file(str(tmp_path / "b" / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-6), k
    logs = [json.loads(l) for l in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logs] == [2, 4, 6, 8] and "l1" in logs[0] and logs[0]["samples_per_s"] > 0
    meta = read_header(tmp_path / "a" / "model.safetensors")
    assert meta["kind"] == "pvqvae" and meta["info"]["part"] == "object" and meta["info"]["step"] == 8
    assert meta["info"]["empty_code"] == 0  # canonicalised at save time
    with pytest.raises(InputError, match="no frame has sdf_64.npz"):
        train_ae(fake_dataset, "hand", tmp_path / "c", steps=1, preset="cpu", split="all", quiet=True)
    with pytest.raises(InputError, match="nothing to resume"):
        train_ae(fake_dataset, "hand", tmp_path / "d", steps=1, resume=True, quiet=True)


def test_ae_loss_decreases(trained):
    for part in ("hand", "object"):
        logs = [json.loads(l) for l in (trained["runs"] / f"ae_{part}" / "log.jsonl").read_text().splitlines()]
        assert logs[-1]["l1"] < 0.8 * logs[0]["l1"], logs


def test_svho_checkpoint_embeds_autoencoders(trained):
    meta = read_header(trained["svho"])
    assert meta["kind"] == "svho"
    assert meta["info"]["ae_hand"]["res"] == 32 and meta["info"]["empty_fraction"] > 0.5
    model, _ = SVHO.load(trained["svho"])
    assert model.ae_hand.empty_code() == 0 and model.ae_object.empty_code() == 0
    logs = [json.loads(l) for l in (trained["runs"] / "svho" / "log.jsonl").read_text().splitlines()]
    assert logs[-1]["ce_object"] < logs[0]["ce_object"]
    assert logs[-1]["ce_mask"] < logs[0]["ce_mask"]


def test_reconstruct_writes_result(hoi, fake_dataset, trained, tmp_path, capsys):
    from hoi_core.result import read_result
    frame = fake_dataset / "frames" / "000003"
    out = tmp_path / "res"
    rc = hoi("reconstruct", frame, "--wrist", "gt", "--views", "0,2,3", "--checkpoint", trained["svho"], "--out", out,
             "--fusion", "mask", "--res", 64)
    assert rc == 0, capsys.readouterr().err
    r = read_result(out)  # validates: world meshes equal wTh applied to the hand-frame ones
    assert [v.name for v in r.views] == ["00", "02", "03"]
    assert r.source["views_used"] == "00,02,03" and r.source["fusion"] == "mask" and r.source["res"] == 64
    # the folder holds what the model reconstructs from these views (not just "some surface", which
    # reconstruct_frame guarantees by raising otherwise): the same meshes as an in-process run, both parts
    from hoi_core.infer.reconstruct import reconstruct_frame
    again, _ = reconstruct_frame(frame, trained["svho"], views="0,2,3", fusion="mask", res=64)
    for part in ("hand", "object"):
        got, want = getattr(r, part), getattr(again, part)
        assert (got is None) == (want is None), part
        if want is not None:
            assert np.array_equal(got.faces, want.faces) and np.allclose(got.vertices, want.vertices, atol=1e-6), part
    assert r.hand is not None and r.object is not None     # the tiny model sees both parts of this frame
    assert r.side == "right" == json.loads((frame / "scene.json").read_text())["hand"]["side"]
    assert r.timings["total_s"] > 0 and "torch" in r.versions
    ann = json.loads((frame / "annotations.json").read_text())
    assert np.allclose(r.wTh, ann["hand"]["wTh"])
    # the hand-frame mesh lies inside the hand-frame grid cube
    m = r.hand if r.hand is not None else r.object
    assert np.all(np.abs(m.vertices - np.array([0.06, 0, -0.03])) <= 0.16 + 1e-6)


def test_reconstruct_errors(hoi, fake_dataset, trained, tmp_path, capsys):
    src = fake_dataset / "frames" / "000003"
    frame = tmp_path / "frame"
    shutil.copytree(src, frame)
    ck = trained["svho"]

    def err(*argv):
        capsys.readouterr()
        assert hoi(*argv) == 2
        return capsys.readouterr().err

    assert "unknown view '7'" in err("reconstruct", frame, "--wrist", "gt", "--views", "0,7", "--checkpoint", ck, "--out", tmp_path / "o1")
    assert "is a 'pvqvae' checkpoint, expected 'svho'" in err(
        "reconstruct", frame, "--wrist", "gt", "--checkpoint", trained["ae_hand"], "--out", tmp_path / "o2")
    assert "--fusion 'max'" in err("reconstruct", frame, "--wrist", "gt", "--fusion", "max", "--checkpoint", ck, "--out", tmp_path / "o3")
    (frame / "views" / "01" / "rgb.png").write_bytes(b"\x89PNG broken")
    e = err("reconstruct", frame, "--wrist", "gt", "--views", "1", "--checkpoint", ck, "--out", tmp_path / "o4")
    assert "01/rgb.png" in e and "corrupt" in e
    from PIL import Image
    Image.new("RGB", (50, 40)).save(frame / "views" / "02" / "rgb.png")
    e = err("reconstruct", frame, "--wrist", "gt", "--views", "2", "--checkpoint", ck, "--out", tmp_path / "o5")
    assert "50×40" in e and "96×96" in e
    (frame / "views" / "00" / "rgb.png").unlink()
    assert "rgb.png: missing" in err("reconstruct", frame, "--wrist", "gt", "--views", "0", "--checkpoint", ck, "--out", tmp_path / "o6")
    assert "no such file" in err("reconstruct", frame, "--wrist", "gt", "--checkpoint", tmp_path / "nope.safetensors", "--out", tmp_path / "o7")
    # field report D12: a corrupt scene.json gave side="right" silently; now the file is named
    (frame / "scene.json").write_text('{"hand": {"side": "left"')
    e = err("reconstruct", frame, "--wrist", "gt", "--views", "3", "--checkpoint", ck, "--out", tmp_path / "o8")
    assert "scene.json: not valid JSON" in e and "Traceback" not in e
    for o in ("o1", "o2", "o3", "o4", "o5", "o6", "o7", "o8"):
        assert not (tmp_path / o).exists()  # nothing half-written


def _last_json(capsys) -> dict:
    """The one JSON object a `--json` command printed on stdout (its tables went to stderr)."""
    out = capsys.readouterr().out.splitlines()
    assert all("NaN" not in line for line in out)     # strict JSON
    assert len(out) == 1, out
    return json.loads(out[0])


def test_eval_ae_and_multiview(hoi, fake_dataset, trained, tmp_path, capsys):
    from hoi_core.cli.eval import plain
    out = tmp_path / "ev"
    assert hoi("eval", "ae", "--dataset", fake_dataset, "--ae-hand", trained["ae_hand"], "--ae-object",
               trained["ae_object"], "--out", out, "--samples", 2000, "--json") == 0
    doc = _last_json(capsys)      # --json (issue 17): the files written and the table, as in ae.json
    written = json.loads((out / "ae.json").read_text())
    assert doc["files"] == [str(out / f"ae.{s}") for s in ("md", "csv", "json")] and doc["frames"] == written["frames"]
    assert doc["columns"] == written["columns"] and doc["table"] == plain(written["table"])   # NaN: null
    rows = list(csv.reader(open(out / "ae.csv")))
    assert rows[0][0] == "model" and rows[0][1:] == ["hand_chamfer_cm2", "hand_fscore@1mm", "hand_fscore@5mm",
                                                    "object_chamfer_cm2", "object_fscore@5mm", "object_fscore@10mm"]
    gt_row = next(r for r in rows if r[0].startswith("GT TSDF"))
    assert float(gt_row[3]) > 0.9  # marching cubes of the GT TSDF is close to the GT mesh at F@5mm
    assert hoi("eval", "multiview", "--method", "svho", "--wrist", "gt", "--dataset", fake_dataset, "--checkpoint", trained["svho"], "--out", out,
               "--repeats", 2, "--max-views", 2, "--fusion", "mean,mask", "--samples", 1000, "--json") == 0
    doc = _last_json(capsys)
    written = json.loads((out / "multiview.json").read_text())
    assert doc["rows"] == plain(written["rows"]) and doc["repeats"] == 2 and str(out / "multiview.png") in doc["files"]
    rows = list(csv.DictReader(open(out / "multiview.csv")))
    assert len(rows) == 2 * 2 * 2  # fusions × alignments × view counts
    assert {r["align"] for r in rows} == {"gf", "hand-frame"} and {r["views"] for r in rows} == {"1", "2"}
    assert (out / "multiview.png").stat().st_size > 10_000
    md = (out / "multiview.md").read_text()
    assert "### alignment `gf`" in md and "±" in md
    capsys.readouterr()
    assert hoi("eval", "multiview", "--method", "svho", "--wrist", "gt", "--dataset", fake_dataset, "--checkpoint", trained["svho"], "--out", out,
               "--fusion", "vote") == 2
    assert "--fusion 'vote'" in capsys.readouterr().err
