"""The hull resolver: model shapes, checkpoints, the hull bank (determinism, resume), a tiny training
run, resolve/carve, and the CLI."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from estimate_scene import apply, rot, views_of
from hoi_core.errors import InputError
from hoi_core.models.resolver import CHANNELS, Resolver, carve, features, free_space, resolve, resolver_config

RES = 32


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    torch.set_num_threads(1)


# ------------------------------------------------------------------------------------------------
# a template dataset: the built-in hand holding a box above a table, one distractor
# ------------------------------------------------------------------------------------------------
def write_ply(path: Path, v, f):
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path, encoding="binary")


@pytest.fixture(scope="module")
def templates(tmp_path_factory) -> Path:
    import trimesh

    from hoi_core.hand.frames import mTh
    from hoi_core.hand.numpy_hand import builtin_arrays, forward_numpy
    from hoi_core.hand.poses import preset

    arr = builtin_arrays("right")
    root = tmp_path_factory.mktemp("templates")
    lines = []
    for i in range(3):
        fid = f"{i:06d}"
        fd = root / "frames" / fid
        pose = preset("flat")
        v = np.asarray(forward_numpy(arr, hand_pose=pose[None], betas=np.zeros((1, 10)))[0]).reshape(-1, 3)
        hTm = np.linalg.inv(mTh(arr, np.zeros((1, 10)))[0])
        hand_h = apply(hTm, v)
        wTh = np.eye(4)
        wTh[:3, :3] = rot([0.0, 0.0, 1.0], 0.8 * i) @ rot([1.0, 0.0, 0.0], np.pi)  # palm down
        wTh[:3, 3] = [0.02 * i, 0.0, 0.2]
        hTo = np.eye(4)
        hTo[:3, 3] = [0.07, 0.0, -0.065]
        wTo = wTh @ hTo
        box = trimesh.creation.box(extents=[0.05, 0.04, 0.06])
        write_ply(fd / "meshes" / "hand.ply", apply(wTh, hand_h), arr["faces"])
        write_ply(fd / "meshes" / "object.ply", apply(wTo, box.vertices), box.faces)
        d = trimesh.creation.cylinder(radius=0.03, height=0.1)
        np.savez(fd / "distractor_00.npz", vertices=np.asarray(d.vertices) + [0, 0, 0.05], faces=d.faces)
        dT = np.eye(4)
        dT[:3, 3] = [0.25, 0.1, 0.0]
        spec = {"id": fid, "table": {"size": [1.2, 1.0], "wTt": np.eye(4).tolist()},
                "distractors": [{"category": "can", "mesh": "distractor_00.npz", "wTo": dT.tolist()}]}
        (fd / "scene.json").write_text(json.dumps(spec))
        ann = {"hand": {"wTh": wTh.tolist(), "side": "right", "hand_pose": [float(x) for x in pose]},
               "object": {"wTo": wTo.tolist(), "category": "box"}}
        (fd / "annotations.json").write_text(json.dumps(ann))
        lines.append(json.dumps({"id": fid, "split": "test" if i == 2 else "train"}))
    (root / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


def bank_settings(templates, **kw):
    from hoi_core.train.hull_bank import HullBankSettings

    base = dict(res=RES, views=(2, 4), size=(64, 96), categories=("can", "box"), templates=(str(templates),))
    base.update(kw)
    return HullBankSettings(**base)


@pytest.fixture(scope="module")
def bank(templates, tmp_path_factory) -> Path:
    from hoi_core.train.hull_bank import build_hull_bank

    out = tmp_path_factory.mktemp("hb") / "bank"
    rep = build_hull_bank(out, 10, seed=5, settings=bank_settings(templates), shard_size=4, progress=False)
    assert rep["written"] == 3 and rep["skipped"] == 0 and rep["failed"] == []
    return out


def tiny_cfg(**kw):
    return resolver_config("tiny", {"res": RES, **kw})


# ------------------------------------------------------------------------------------------------
# model
# ------------------------------------------------------------------------------------------------
def test_tiny_forward_shape():
    m = Resolver(tiny_cfg())
    for d in (16, 32):
        out = m(torch.zeros(2, len(CHANNELS), d, d, d))
        assert out.shape == (2, d, d, d)
    assert 0 < m.n_parameters() < 50_000
    assert 300_000 <= Resolver("cpu").n_parameters() <= 1_000_000
    with pytest.raises(InputError):
        m(torch.zeros(1, 3, 16, 16, 16))
    with pytest.raises(InputError):
        m(torch.zeros(1, len(CHANNELS), 18, 16, 16))
    with pytest.raises(InputError):
        resolver_config("tiny", {"channels": [6, 8, 16], "groups": 4})
    with pytest.raises(InputError):
        resolver_config("nope")


def test_checkpoint_round_trip_and_kind(tmp_path):
    from hoi_core.models.checkpoint import save_checkpoint
    from hoi_core.models.pvqvae import PVQVAE

    torch.manual_seed(0)
    m = Resolver(tiny_cfg()).eval()
    p = tmp_path / "r.safetensors"
    m.save(p, info={"step": 3})
    m2, meta = Resolver.load(p)
    assert meta["kind"] == "resolver" and meta["info"]["step"] == 3
    assert tuple(meta["config"]["inputs"]) == CHANNELS
    x = torch.randn(1, len(CHANNELS), 16, 16, 16)
    with torch.no_grad():
        torch.testing.assert_close(m(x), m2(x))
    # another kind is refused by name, both ways
    other = tmp_path / "other.safetensors"
    save_checkpoint(other, "svho", {}, {"w": torch.zeros(1)})
    with pytest.raises(InputError, match="'svho'.*expected 'resolver'"):
        Resolver.load(other)
    with pytest.raises(InputError, match="'resolver'"):
        PVQVAE.load(p)
    # a config whose input signature differs is refused
    bad = tmp_path / "bad.safetensors"
    cfg = json.loads(json.dumps(meta["config"]))
    cfg["inputs"] = list(CHANNELS[:-1]) + ["skeletal"]
    save_checkpoint(bad, "resolver", cfg, dict(m.state_dict()))
    with pytest.raises(InputError, match="inputs"):
        Resolver.load(bad)


# ------------------------------------------------------------------------------------------------
# bank
# ------------------------------------------------------------------------------------------------
def test_bank_content(bank):
    from hoi_core.train.hull_bank import load_bank

    meta = json.loads((bank / "bank.json").read_text())
    assert meta["format"] == "hoi-hull-bank" and meta["n"] == 10 and meta["channels"] == list(CHANNELS)
    from dataclasses import asdict

    from hoi_core.estimate.hull import HullParams

    assert meta["hull_params"] == json.loads(json.dumps(asdict(HullParams())))
    d = load_bank(bank)
    assert d["x"].shape == (10, len(CHANNELS), RES, RES, RES) and d["x"].dtype == np.float16
    assert d["y"].shape == (10, RES, RES, RES) and d["y"].dtype == np.float16
    assert np.all(np.abs(d["y"]) <= 1) and (d["y"] < 0).any()
    x = d["x"].astype(np.float32)
    assert np.all((x[:, :5] >= 0) & (x[:, :5] <= 1)) and np.all(np.abs(x[:, 5:]) <= 1)
    np.testing.assert_allclose(x[:, 0] + x[:, 1] + x[:, 2], (x[:, 3] > 0).astype(np.float32), atol=2e-3)
    assert set(d["n_views"].tolist()) <= {2, 3, 4}
    assert all(s.startswith(("template:", "new:")) for s in d["source"])
    # the hull (channel 4) overlaps the object (target < 0) in most samples
    inter = ((x[:, 4] > 0.5) & (d["y"] < 0)).sum((1, 2, 3))
    assert (inter > 0).mean() >= 0.7


def test_bank_deterministic_and_resumable(bank, templates, tmp_path):
    from hoi_core.train.hull_bank import build_hull_bank, shard_path

    out = tmp_path / "again"
    build_hull_bank(out, 10, seed=5, settings=bank_settings(templates), shard_size=4, shard=(1, 2), progress=False)
    assert [p.name for p in sorted((out / "shards").iterdir())] == ["shard_00001.npz"]
    rep = build_hull_bank(out, 10, seed=5, settings=bank_settings(templates), shard_size=4, progress=False)
    assert rep["written"] == 2 and rep["skipped"] == 1
    for k in range(3):
        with np.load(shard_path(bank, k)) as a, np.load(shard_path(out, k)) as b:
            for key in ("x", "y", "ids", "n_views", "source"):
                np.testing.assert_array_equal(a[key], b[key])
    # another seed, another bank; other settings in the same folder are refused
    with np.load(shard_path(bank, 0)) as a:
        other = tmp_path / "other"
        build_hull_bank(other, 4, seed=6, settings=bank_settings(templates), shard_size=4, progress=False)
        with np.load(shard_path(other, 0)) as b:
            assert not np.array_equal(a["y"], b["y"])
    with pytest.raises(InputError, match="other settings"):
        build_hull_bank(out, 10, seed=5, settings=bank_settings(templates, corrupt_prob=0.1), shard_size=4,
                        progress=False)
    with pytest.raises(InputError):
        build_hull_bank(tmp_path / "x", 4, settings=bank_settings(templates, views=(3, 2)), progress=False)


def test_corrupt_labels_changes_only_boundaries_and_blobs():
    from hoi_core.train.hull_bank import corrupt_labels

    lab = np.zeros((64, 64), np.uint8)
    lab[20:40, 20:40] = 2
    lab[30:45, 35:50] = 1
    rng = np.random.default_rng(0)
    changed = []
    for _ in range(10):
        c = corrupt_labels(lab, rng, 2, 2)
        assert c.shape == lab.shape and c.dtype == lab.dtype and set(np.unique(c)) <= {0, 1, 2, 3}
        changed.append((c != lab).mean())
    assert 0 < np.mean(changed) < 0.1


# ------------------------------------------------------------------------------------------------
# training
# ------------------------------------------------------------------------------------------------
def test_tiny_training_lowers_loss_and_resumes(bank, tmp_path):
    from hoi_core.train.resolver import train_resolver

    run = tmp_path / "run"
    r = train_resolver([bank], run, preset="tiny", steps=30, batch=2, lr=1e-2, seed=0, ckpt_every=15,
                       log_every=5, device="cpu", quiet=True, overrides={"res": RES}, val=2)
    logs = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]
    train = [l for l in logs if "loss" in l]
    assert train[-1]["loss"] < train[0]["loss"]
    vals = [l for l in logs if "val_l1" in l]
    assert len(vals) == 2 and vals[-1]["val_l1"] < 1.0
    m, meta = Resolver.load(r["checkpoint"])
    assert meta["info"]["step"] == 30 and meta["info"]["n_val"] == 2
    assert m.cfg.level == vals[-1]["level"] and vals[-1]["val_iou_level"] >= vals[-1]["val_iou"]
    with pytest.raises(InputError, match="resume"):
        train_resolver([bank], run, preset="tiny", steps=30, device="cpu", quiet=True, overrides={"res": RES})
    r2 = train_resolver([bank], run, preset="tiny", steps=40, batch=2, lr=1e-2, seed=0, resume=True,
                        ckpt_every=10, log_every=5, device="cpu", quiet=True, val=2)
    assert r2["step"] == 40
    with pytest.raises(InputError, match="not a hull bank"):
        train_resolver([tmp_path], tmp_path / "r3", preset="tiny", steps=1, device="cpu", quiet=True)


# ------------------------------------------------------------------------------------------------
# resolve and carve
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hull32(hoi_scene):
    from hoi_core.estimate.hull import occlusion_hull
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.sdf import mesh_to_tsdf

    g = hand_grid(RES)
    hand_tsdf = mesh_to_tsdf(hoi_scene["hand_h"][0], hoi_scene["hand_h"][1], g, 0.02)
    h = occlusion_hull(views_of(hoi_scene), hoi_scene["wTh"], g, hand_depth=hoi_scene["hand_depth"],
                       hand_inside=hand_tsdf < 0)
    return h, hand_tsdf


def test_features_and_resolve(hull32):
    h, hand_tsdf = hull32
    x = features(h, hand_tsdf)
    assert x.shape == (len(CHANNELS), RES, RES, RES) and x.dtype == np.float32
    np.testing.assert_array_equal(x[4] > 0.5, h.occupied)
    m = Resolver(tiny_cfg())
    s = resolve(m, h, hand_tsdf)
    assert s.shape == (RES,) * 3 and s.dtype == np.float32 and np.abs(s).max() <= 0.02 + 1e-6
    # tiled inference covers the whole grid with finite values in range
    st = resolve(m, h, hand_tsdf, tile=16)
    assert st.shape == s.shape and np.all(np.isfinite(st)) and np.abs(st).max() <= 0.02 + 1e-6
    # residual model: untrained, it returns the hull (same occupancy)
    assert m.cfg.residual > 0
    np.testing.assert_array_equal(s < 0, h.occupied)
    # a checkpoint config from before the residual option means "no residual"
    old = {k: v for k, v in m.cfg.__dict__.items() if k != "residual"}
    assert resolver_config(old).residual == 0.0
    with pytest.raises(InputError, match="grid"):
        resolve(Resolver(resolver_config("tiny")), h, hand_tsdf)   # a 64³ model, a 32³ hull
    with pytest.raises(InputError, match="hand_tsdf"):
        features(h, np.zeros((8, 8, 8)))


def test_calibrate_level_recovers_a_shift():
    from hoi_core.models.resolver import calibrate_level

    rng = np.random.default_rng(0)
    targets = [np.clip(rng.normal(0, 0.6, (8, 8, 8)), -1, 1) for _ in range(3)]
    preds = [t - 0.3 for t in targets]        # a model that says "inside" too eagerly by 0.3
    level, ious = calibrate_level(preds, targets)
    assert level == pytest.approx(-0.3) and ious[level] == 1.0 and ious[0.0] < 1.0


def test_carve_never_adds_occupied_voxels(hull32):
    h, _ = hull32
    rng = np.random.default_rng(0)
    free = free_space(h)
    assert free.any() and not (free & h.occupied).any()
    for _ in range(5):
        prior = rng.uniform(-0.02, 0.02, h.grid.shape).astype(np.float32)
        out = carve(prior, h)
        assert out.shape == prior.shape and out.dtype == np.float32
        occ = out < 0
        assert not (occ & ~(prior < 0)).any()       # never adds
        assert not (occ & free).any()               # free space is never object
        occ_h = carve(prior, h, mode="hull") < 0
        assert not (occ_h & ~h.occupied).any()      # "hull" mode: inside the hull only
    # a prior that is all object becomes at most the allowed region
    full = carve(np.full(h.grid.shape, -0.02, np.float32), h)
    np.testing.assert_array_equal(full < 0, ~free)
    with pytest.raises(InputError):
        carve(np.zeros((4, 4, 4)), h)
    with pytest.raises(InputError, match="mode"):
        carve(np.zeros(h.grid.shape), h, mode="nope")


# ------------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------------
def test_cli_hull_bank_and_train(templates, tmp_path, capsys):
    from hoi_core.cli import resolver as cli

    parser = argparse.ArgumentParser(prog="hoi")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    out = tmp_path / "clibank"
    args = parser.parse_args(["dataset", "hull-bank", "--templates", str(templates), "--out", str(out), "--n", "3",
                              "--seed", "1", "--res", str(RES), "--cameras", "2,3", "--size", "64,80",
                              "--categories", "box", "--shard-size", "2", "--no-progress"])
    assert args.func(args) == 0
    assert "2 shards written" in capsys.readouterr().out
    # --json (issue 17): the counts as one object; a second run finds both shards done
    args = parser.parse_args(["dataset", "hull-bank", "--templates", str(templates), "--out", str(out), "--n", "3",
                              "--seed", "1", "--res", str(RES), "--cameras", "2,3", "--size", "64,80",
                              "--categories", "box", "--shard-size", "2", "--no-progress", "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == {"out": str(out), "written": 0, "skipped": 2, "redrawn": 0, "failed": 0, "failed_samples": [],
                   "shard": [0, 1], "shards": 2, "n": 3}
    args = parser.parse_args(["train", "resolver", "--bank", str(out), "--out", str(tmp_path / "r"), "--config",
                              "tiny", "--set", f"res={RES}", "--steps", "3", "--batch", "1", "--val", "1",
                              "--device", "cpu", "--quiet", "--ckpt-every", "3", "--json"])
    assert args.func(args) == 0
    assert (tmp_path / "r" / "model.safetensors").is_file()
    doc = json.loads(capsys.readouterr().out)
    log = [json.loads(x) for x in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    assert doc["out"] == str(tmp_path / "r") and doc["model"] == str(tmp_path / "r" / "model.safetensors")
    assert doc["steps"] == 3 and doc["last_log"] == log[-2] and doc["last_log"]["step"] == 3   # the last training line
    assert {"step": 3, **doc["val"]} == log[-1] and set(doc["val"]) >= {"val_l1", "val_iou"}   # its validation
    with pytest.raises(InputError, match="--cameras"):
        args = parser.parse_args(["dataset", "hull-bank", "--templates", str(templates), "--out", str(out),
                                  "--n", "3", "--cameras", "a,b"])
        args.func(args)
