"""iHOI end to end on the analytic fake dataset (conftest.py): trainer (resume), overfit, refinement,
``hoi reconstruct --method ihoi``, ``hoi eval ihoi``, checkpoint and argument errors."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hoi_core.cli import main as cli_main
from hoi_core.errors import InputError
from hoi_core.models.ihoi import IHOI
from hoi_core.train.ihoi import train_ihoi

MINE = ["hoi_core.cli.train", "hoi_core.cli.reconstruct", "hoi_core.cli.eval_models", "hoi_core.cli.dataset_sdf"]
KW = dict(preset="tiny", batch=3, lr=3e-3, split="all", log_every=50, device="cpu", n_samples=1000, quiet=True)


@pytest.fixture
def hoi(monkeypatch):
    monkeypatch.setattr(cli_main, "COMMAND_MODULES", MINE)
    return lambda *argv: cli_main.main([str(a) for a in argv])


@pytest.fixture(scope="module")
def ihoi_ckpt(fake_dataset, tmp_path_factory):
    r = train_ihoi(fake_dataset, tmp_path_factory.mktemp("ihoi") / "run", steps=30, ckpt_every=30, seed=1, **KW)
    return r["checkpoint"]


def test_training_writes_samples_and_resumes_bit_for_bit(fake_dataset, ihoi_ckpt, tmp_path):
    frames = sorted((fake_dataset / "frames").iterdir())
    assert all((f / "sdf_samples_1000.npz").is_file() for f in frames)
    a = train_ihoi(fake_dataset, tmp_path / "a", steps=6, ckpt_every=6, seed=4, **KW)
    b1 = train_ihoi(fake_dataset, tmp_path / "b", steps=3, ckpt_every=3, seed=4, **KW)
    assert b1["step"] == 3
    b = train_ihoi(fake_dataset, tmp_path / "b", steps=6, ckpt_every=3, seed=4, resume=True, **KW)
    ta, tb = load_file(a["checkpoint"]), load_file(b["checkpoint"])
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)
    model, meta = IHOI.load(ihoi_ckpt)
    assert meta["kind"] == "ihoi" and meta["info"]["signature"]["embed"] == "joints"
    assert meta["info"]["hand_source"] == "annotation+noise" and meta["info"]["n_frames"] == 4
    with pytest.raises(InputError, match="holds a training run"):
        train_ihoi(fake_dataset, tmp_path / "a", steps=6, **KW)


def test_the_network_fits_one_shape(fake_dataset):
    """Overfit: one frame, one fixed view, no noise — the SDF error must fall far below the start."""
    from hoi_core.geometry.sdf_samples import load_frame_samples, process_dataset
    from hoi_core.hand.embedding import hand_frame_output
    from hoi_core.hand.model import HandModel
    from hoi_core.models.configs import ihoi_config
    from hoi_core.models.svho import crop_to_grid
    from hoi_core.train.datasets import frame_wTh, load_view

    frame = sorted((fake_dataset / "frames").iterdir())[0]
    process_dataset([frame], 1000, progress=False)
    s = load_frame_samples(frame / "sdf_samples_1000.npz")
    torch.manual_seed(0)
    model = IHOI(ihoi_config("tiny", hidden=64, layers=4, skip=2))
    v = load_view(frame, "00")
    cTh = v.cTw @ frame_wTh(frame)
    img, Kc, _ = crop_to_grid(v.image, v.K, cTh, model.cfg.image_size)
    args = (torch.from_numpy(img)[None, None].float(), torch.from_numpy(Kc)[None, None].float(),
            torch.from_numpy(cTh)[None, None].float(), torch.ones(1, 1, dtype=torch.bool))
    pts = torch.from_numpy(s["points"])[None]
    gt = torch.from_numpy(s["sdf"])[None]
    hand = hand_frame_output(HandModel.builtin(), torch.zeros(1, 45))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(250):
        loss, logs = model.loss(model(*args, pts, hand=hand), gt)
        first = first or logs["l1_sdf"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        _, logs = model.loss(model(*args, pts, hand=hand), gt)
    assert logs["l1_sdf"] < 0.12 < first and logs["sign_acc"] > 0.93


def test_refinement_reduces_penetration():
    """A ball pushed into the fingers of the flat hand: refinement moves the fingers out of it."""
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.hand.embedding import hand_frame_output
    from hoi_core.hand.model import HandModel
    from hoi_core.infer.ihoi import HandInput, refine_hand

    hm = HandModel.builtin()
    v = hand_frame_output(hm, torch.zeros(1, 45)).vertices[0].numpy()
    tip = v[:, 0].argmax()
    centre = v[tip] + np.array([-0.02, 0.0, -0.025])           # below the middle finger, touching it
    g = hand_grid(64)
    tsdf = np.clip(np.linalg.norm(g.points(flat=True) - centre, axis=1) - 0.03, -0.02, 0.02).reshape(g.shape)
    hand = HandInput(np.eye(4), np.zeros(45), np.zeros(10), "right")
    hp, st = refine_hand(tsdf.astype(np.float32), g, hand, steps=80)
    assert st["penetrating_vertices_before"] > 20
    assert st["penetration_max_mm_after"] < 0.6 * st["penetration_max_mm_before"]
    assert st["penetrating_vertices_after"] < st["penetrating_vertices_before"]
    from hoi_core.hand import limits
    assert np.allclose(limits.clamp(hp), hp, atol=1e-6)                        # within the joint limits


def test_reconstruct_and_eval_through_the_cli(hoi, fake_dataset, ihoi_ckpt, tmp_path, capsys):
    frame = sorted((fake_dataset / "frames").iterdir())[0]
    out = tmp_path / "r1"
    assert hoi("reconstruct", frame, "--method", "ihoi", "--views", "00", "--wrist", "gt",
               "--checkpoint", ihoi_ckpt, "--out", out, "--json") == 0
    summary = json.loads(capsys.readouterr().out)     # --json: one object, nothing else on stdout
    assert summary["out"] == str(out) and summary["method"] == "ihoi" and summary["views"] == "00"
    assert summary["object"]["faces"] > 0 and summary["hand"]["vertices"] > 0 and summary["timings"]["total_s"] > 0
    res = json.loads((out / "result.json").read_text())
    assert res["source"]["method"] == "ihoi" and res["source"]["views_used"] == "00"
    assert res["source"]["carved"] is False and res["source"]["refined"] is True
    assert len(res["hand"]["params"]["hand_pose"]) == 45 and len(res["hand"]["joints_w"]) == 21
    out2 = tmp_path / "r2"
    assert hoi("reconstruct", frame, "--method", "ihoi", "--views", "00,01,02", "--wrist", "gt", "--no-refine",
               "--carve", "--checkpoint", ihoi_ckpt, "--out", out2) == 0
    res2 = json.loads((out2 / "result.json").read_text())
    assert res2["source"]["carved"] is True and res2["source"]["refined"] is False
    assert hoi("reconstruct", frame, "--method", "ihoi", "--fusion", "mask", "--checkpoint", ihoi_ckpt,
               "--out", tmp_path / "r3") == 2
    assert hoi("reconstruct", frame, "--carve", "--out", tmp_path / "r4") == 2
    ev = tmp_path / "ev"
    capsys.readouterr()
    assert hoi("eval", "ihoi", "--dataset", fake_dataset, "--checkpoint", f"joints={ihoi_ckpt}", "--hand", "gt,noisy",
               "--view-counts", "1,2", "--per-frame", "1", "--split", "all", "--no-svho", "--samples", "1000",
               "--out", ev, "--json") == 0
    summary = json.loads((ev / "ihoi.json").read_text())
    from hoi_core.cli.eval import plain
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 1             # --json: one object on stdout (the table went to stderr)
    doc = json.loads(printed[0])
    assert doc["files"] == [str(ev / f"ihoi.{s}") for s in ("md", "csv", "json")]
    assert doc["rows"] == plain(summary["rows"]) and doc["columns"] == summary["columns"] and doc["per_frame"] == 1
    keys = {(r["method"], r["hand"], r["views"]) for r in summary["rows"]}
    assert {("joints", "gt", 1), ("joints", "noisy", 1), ("joints", "gt", 2), ("joints+hull", "gt", 2)} <= keys
    for r in summary["rows"]:
        assert r["n"] + r["failures"] == 4
    assert "object F@10mm" in (ev / "ihoi.md").read_text()


def test_checkpoint_and_argument_errors(hoi, fake_dataset, tmp_path, capsys):
    from hoi_core.models.segmenter import Segmenter
    Segmenter("tiny").save(tmp_path / "seg.safetensors")
    with pytest.raises(InputError, match="ihoi"):
        IHOI.load(tmp_path / "seg.safetensors")
    with pytest.raises(SystemExit):
        hoi("train", "ihoi", "--dataset", fake_dataset, "--out", tmp_path / "x", "--theta-jitter", "-1")
    assert hoi("train", "ihoi", "--dataset", fake_dataset, "--out", tmp_path / "y", "--set", "embed=\"pose\"",
               "--config", "tiny") == 2
    assert "embed" in capsys.readouterr().err


def test_near_surface_decoding_matches_dense(fake_dataset, ihoi_ckpt):
    from hoi_core.infer.ihoi import hand_from_annotations, predict_sdf
    from hoi_core.infer.image_only import load_image_views

    frame = sorted((fake_dataset / "frames").iterdir())[1]
    model, _ = IHOI.load(ihoi_ckpt)
    views = load_image_views(frame, "00,02")
    hand = hand_from_annotations(frame)
    st_d, st_n = {}, {}
    dense = predict_sdf(model, views, hand, 64, decode="dense", stats=st_d).tsdf
    near = predict_sdf(model, views, hand, 64, decode="near", stats=st_n).tsdf
    band = np.abs(dense) < 0.3 * model.cfg.trunc
    assert band.sum() > 100
    assert np.allclose(near[band], dense[band], atol=1e-5)
    assert np.mean(np.sign(near) == np.sign(dense)) > 0.995
    assert st_n["points"] < st_d["points"] == 64 ** 3
    with pytest.raises(InputError, match="decode"):
        predict_sdf(model, views, hand, 64, decode="fast")


def test_a_failed_training_leaves_no_empty_out_folder(hoi, tmp_path):
    """Issue 17: `hoi train` on a bad dataset used to leave an empty --out behind."""
    (tmp_path / "empty_ds" / "frames").mkdir(parents=True)
    out = tmp_path / "runs" / "new"
    assert hoi("train", "ihoi", "--dataset", tmp_path / "empty_ds", "--out", out, "--config", "tiny") == 2
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    assert hoi("train", "ihoi", "--dataset", tmp_path / "empty_ds", "--out", kept, "--config", "tiny") == 2
    assert (kept / "notes.txt").read_text() == "mine"
