"""Synthetic TSDF banks (``hoi dataset sdf-bank``): content, determinism, resume/shards, errors, and
training an autoencoder on a rendered dataset plus a bank."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hoi_core.errors import InputError
from hoi_core.train.sdf_bank import BankSettings, build_bank

RES = 32


def write_ply(path: Path, v, f):
    import trimesh
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path)


@pytest.fixture(scope="module")
def templates(tmp_path_factory) -> Path:
    """Three frames in the dataset layout (annotations + object mesh); the last one is a test frame."""
    import trimesh

    from hoi_core.hand.poses import preset

    root = tmp_path_factory.mktemp("templates")
    lines = []
    for i in range(3):
        fid = f"{i:06d}"
        fd = root / "frames" / fid
        wTh = np.eye(4)
        wTh[:3, 3] = [0.2 * i, 0.1, 0.5]
        hTo = np.eye(4)
        hTo[:3, 3] = [0.07, 0.0, -0.05 - 0.01 * i]   # under the palm
        wTo = wTh @ hTo
        box = trimesh.creation.box(extents=[0.05, 0.04, 0.06])
        write_ply(fd / "meshes" / "object.ply", box.vertices @ wTo[:3, :3].T + wTo[:3, 3], box.faces)
        ann = {"hand": {"wTh": wTh.tolist(), "side": "right",
                        "hand_pose": [float(x) for x in preset("power" if i else "flat")]},
               "object": {"wTo": wTo.tolist(), "category": "box"}}
        (fd / "annotations.json").write_text(json.dumps(ann))
        lines.append(json.dumps({"id": fid, "split": "test" if i == 2 else "train"}))
    (root / "frames").mkdir(exist_ok=True)
    (root / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


def settings(templates, **kw):
    return BankSettings(res=RES, categories=("can", "box"), templates=(str(templates),), **kw)


@pytest.fixture(scope="module")
def bank(templates, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bank") / "b"
    rep = build_bank(out, 4, seed=3, settings=settings(templates), progress=False)
    assert rep == {"n": 4, "written": 4, "skipped": 0, "failed": []}
    return out


def test_bank_content(bank, templates):
    from hoi_core.geometry.dataset_sdf import load_frame_sdf
    from hoi_core.geometry.grid import DEFAULT_TRUNC
    from hoi_core.train.datasets import frames_with_sdf

    frames = frames_with_sdf(bank, RES, "train")
    assert [f.name for f in frames] == ["000000", "000001", "000002", "000003"]
    meta = json.loads((bank / "bank.json").read_text())
    assert meta["format"] == "hoi-sdf-bank" and meta["n"] == 4 and meta["res"] == RES
    for f in frames:
        d = load_frame_sdf(f / f"sdf_{RES}.npz")
        assert d["grid"].res == RES and d["trunc"] == DEFAULT_TRUNC
        for part in ("hand", "object"):
            a = d[part]
            assert a.shape == (RES,) * 3 and a.dtype == np.float32
            assert a.min() < 0 < a.max() and np.abs(a).max() <= DEFAULT_TRUNC + 1e-6
        info = json.loads((f / "sample.json").read_text())
        # templates come from the train split only (frame 000002 is a test frame)
        assert Path(info["template"]).name in ("000000", "000001")
        assert info["category"] in ("can", "box") and len(info["hand_pose"]) == 45
        # the hand lies along +x from the wrist (hand frame), its inside voxels mostly in front of it
        inside = np.argwhere(d["hand"] < 0)
        xs = d["grid"].center[0] + (inside[:, 0] + 0.5) * d["grid"].side / RES - d["grid"].side / 2
        assert 0.0 < np.median(xs) < 0.12
        # the object was pushed out of the hand: little overlap of the two insides
        overlap = np.logical_and(d["hand"] < 0, d["object"] < 0).sum() / max((d["hand"] < 0).sum(), 1)
        assert overlap < 0.2


def test_bank_deterministic_resume_and_shards(bank, templates, tmp_path):
    st = settings(templates)
    a = tmp_path / "a"
    build_bank(a, 2, seed=3, settings=st, progress=False)
    rep = build_bank(a, 4, seed=3, settings=st, progress=False)     # grows and resumes
    assert rep["written"] == 2 and rep["skipped"] == 2
    b = tmp_path / "b"
    for k in (1, 0):
        build_bank(b, 4, seed=3, settings=st, shard=(k, 2), progress=False)
    for other in (a, b):
        assert (other / "index.jsonl").read_text() == (bank / "index.jsonl").read_text()
        for i in range(4):
            x = np.load(bank / "frames" / f"{i:06d}" / f"sdf_{RES}.npz")
            y = np.load(other / "frames" / f"{i:06d}" / f"sdf_{RES}.npz")
            for part in ("hand", "object"):
                np.testing.assert_array_equal(x[part], y[part])
    c = tmp_path / "c"
    build_bank(c, 1, seed=4, settings=st, progress=False)
    x = np.load(bank / "frames" / "000000" / f"sdf_{RES}.npz")["hand"]
    assert not np.array_equal(x, np.load(c / "frames" / "000000" / f"sdf_{RES}.npz")["hand"])
    assert not list(a.rglob(".tmp-*"))


def test_bank_errors(bank, templates, tmp_path):
    with pytest.raises(InputError, match="other settings"):
        build_bank(bank, 4, seed=4, settings=settings(templates), progress=False)
    with pytest.raises(InputError, match="no right-hand frames in split 'val'"):
        build_bank(tmp_path / "v", 1, settings=settings(templates, template_split="val"), progress=False)
    with pytest.raises(InputError, match="unknown teapot"):
        BankSettings(categories=("teapot",), templates=(str(templates),)).check()
    with pytest.raises(InputError, match="--templates"):
        BankSettings().check()
    with pytest.raises(InputError, match="--shard"):
        build_bank(tmp_path / "s", 1, settings=settings(templates), shard=(2, 2), progress=False)
    with pytest.raises(InputError, match="not a folder"):
        build_bank(tmp_path / "m", 1, settings=BankSettings(res=RES, templates=(str(tmp_path / "missing"),)),
                   progress=False)


def test_bank_cli(templates, tmp_path, capsys):
    from hoi_core.cli.main import main

    out = tmp_path / "cli"
    assert main(["dataset", "sdf-bank", "--out", str(out), "--templates", str(templates), "--n", "2",
                 "--res", str(RES), "--categories", "ball", "--no-progress", "--json"]) == 0
    assert len((out / "index.jsonl").read_text().splitlines()) == 2
    assert json.loads(capsys.readouterr().out) == {"out": str(out), "written": 2, "skipped": 0, "failed": 0,
                                                    "failures": [], "shard": [0, 1], "n": 2}   # --json (issue 17)
    assert main(["dataset", "sdf-bank", "--out", str(out), "--templates", str(templates), "--n", "2",
                 "--res", str(RES), "--shard", "x"]) == 2


def test_train_ae_on_dataset_plus_bank(fake_dataset, bank, tmp_path):
    from hoi_core.models.checkpoint import read_header
    from hoi_core.train.ae import train_ae

    r = train_ae([fake_dataset, bank], "hand", tmp_path / "ae", preset="tiny", steps=3, batch=2, split="train",
                 quiet=True)
    info = read_header(r["checkpoint"])["info"]
    assert info["n_frames"] == 3 + 4  # fake dataset: 3 train frames; bank: 4
    assert info["dataset"] == [str(Path(fake_dataset).resolve()), str(Path(bank).resolve())]



def test_reconstruct_leaves_autograd_on(trained, fake_dataset):
    """Reconstruction once switched autograd off for the whole process (a later training step in the
    same process then failed with "does not require grad"); inference must be scoped."""
    import torch

    from hoi_core.infer.reconstruct import reconstruct_frame

    assert torch.is_grad_enabled()
    res = reconstruct_frame(fake_dataset / "frames" / "000003", trained["svho"], views="00,01")
    assert res is not None
    assert torch.is_grad_enabled()
