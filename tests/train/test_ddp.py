"""Data-parallel training (hoi_core/train/ddp.py) with real torchrun processes on the CPU (Gloo):
``python -m torch.distributed.run --nproc_per_node 2 -m hoi_core train ... --ddp`` on the analytic
fake dataset of conftest.py, against the same runs in one process with the same global batch.

Measured agreement (2 processes vs 1, float32): P-VQ-VAE and iHOI log values within ~1e-7 relative,
SVHO within ~5e-5 after a few steps (Adam turns float rounding in near-zero gradients into
parameter differences of up to ~lr; the losses stay close); a DDP resume equals the straight DDP run
bit for bit.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hoi_core.cli import main as cli_main
from hoi_core.errors import InputError
from hoi_core.models.checkpoint import read_header
from hoi_core.train.ae import train_ae

ROOT = Path(__file__).resolve().parents[2]
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT", "LOCAL_WORLD_SIZE",
                "GROUP_RANK", "ROLE_RANK", "TORCHELASTIC_RUN_ID")
#: one P-VQ-VAE run: restart checks every 2 steps, so dead-code restarts happen within the run
AE = ["--part", "object", "--config", "tiny", "--lr", "3e-3", "--seed", "5", "--split", "all",
      "--log-every", "1", "--ckpt-every", "2", "--device", "cpu", "--set", "n_query=512", "--set", "restart_interval=2"]
LOSS_KEYS = {"ae": ("l1", "codebook", "commit"), "svho": ("ce_hand", "ce_object", "ce_mask"),
             "ihoi": ("l1_sdf", "ce_mask")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(*argv, nproc: int = 2) -> subprocess.CompletedProcess:
    """The user's command: torchrun (``python -m torch.distributed.run``) starting ``-m hoi_core``."""
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_ENV}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(nproc),
           "--master_addr", "127.0.0.1", "--master_port", str(free_port()), "-m", "hoi_core", *map(str, argv)]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"{' '.join(cmd)}\n{p.stdout[-3000:]}\n{p.stderr[-4000:]}"
    return p


def logs(run: Path) -> list[dict]:
    return [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]


def assert_same_losses(a: Path, b: Path, keys, rtol: float):
    la, lb = logs(a), logs(b)
    assert [r["step"] for r in la] == [r["step"] for r in lb]
    for ra, rb in zip(la, lb):
        for k in keys:
            assert ra[k] == pytest.approx(rb[k], rel=rtol), (ra["step"], k, ra[k], rb[k])


@pytest.fixture(scope="module")
def ae_runs(fake_dataset, tmp_path_factory):
    """The P-VQ-VAE run three ways: one process (in this process, no --ddp), 2 processes straight,
    2 processes for 2 steps then --resume to 4."""
    root = tmp_path_factory.mktemp("ddp_ae")
    train_ae(fake_dataset, "object", root / "one", preset="tiny", steps=4, batch=4, lr=3e-3, seed=5, split="all",
             ckpt_every=2, log_every=1, device="cpu", quiet=True, overrides={"n_query": 512, "restart_interval": 2})
    ae = ["train", "ae", "--dataset", fake_dataset, "--batch", 4, *AE, "--ddp"]
    straight = torchrun(*ae, "--out", root / "ddp", "--steps", 4)
    resumed = [*ae, "--out", root / "resumed", "--quiet"]
    torchrun(*resumed, "--steps", 2)
    resumed_json = torchrun(*resumed, "--steps", 4, "--resume", "--json").stdout
    return {"root": root, "stdout": straight.stdout, "resumed_json": resumed_json}


def test_two_processes_train_the_autoencoder_of_one(ae_runs):
    from hoi_core.models.pvqvae import PVQVAE
    one, ddp = ae_runs["root"] / "one", ae_runs["root"] / "ddp"
    assert_same_losses(one, ddp, LOSS_KEYS["ae"], rtol=1e-4)
    # the codebook restarts (all-gathered latents, summed usage) happened, and the same ones
    assert [r["restarted"] for r in logs(one)] == [r["restarted"] for r in logs(ddp)]
    assert sum(r["restarted"] for r in logs(ddp)) > 0
    model, meta = PVQVAE.load(ddp / "model.safetensors")          # the plain model, the usual loader
    assert meta["info"]["step"] == 4 and meta["info"]["batch"] == 4
    assert meta["info"]["ddp"] == {"world": 2, "backend": "gloo", "rank_divergence": 0.0}
    assert int(model.quantizer.n_restarts) == read_header(one / "model.safetensors")["info"]["n_restarts"] >= 1
    a, b = load_file(str(one / "model.safetensors")), load_file(str(ddp / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5), k
    # rank 0 alone prints and logs
    out = ae_runs["stdout"]
    assert out.count("checkpoint: ") == 1 and out.count("step 4/4") == 1
    assert "ddp: 2 processes (gloo, cpu); global batch 4, 2 per process" in out


def test_ddp_resume_continues_the_run_exactly(ae_runs):
    ddp, resumed = ae_runs["root"] / "ddp", ae_runs["root"] / "resumed"
    assert [r["step"] for r in logs(resumed)] == [1, 2, 3, 4]
    for name in ("model.safetensors", "train_state.safetensors"):
        a, b = load_file(str(ddp / name)), load_file(str(resumed / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name
    assert [r["l1"] for r in logs(ddp)] == [r["l1"] for r in logs(resumed)]
    # --json (issue 17): rank 0 alone prints the run's summary, one object on stdout
    lines = ae_runs["resumed_json"].splitlines()
    assert len(lines) == 1, lines
    assert json.loads(lines[0]) == {"out": str(resumed), "model": str(resumed / "model.safetensors"), "steps": 4,
                                    "last_log": logs(resumed)[-1]}


def test_two_processes_train_svho_and_ihoi_of_one(fake_dataset, ae_runs, tmp_path):
    """BatchNorm of the whole batch, the class-weighted CE (SVHO) and the mask CE over a varying number
    of views (iHOI) normalised over the whole batch."""
    from hoi_core.models.ihoi import IHOI
    from hoi_core.models.svho import SVHO
    from hoi_core.train.ihoi import train_ihoi
    from hoi_core.train.svho import train_svho

    ae_h = train_ae(fake_dataset, "hand", tmp_path / "ae_h", preset="tiny", steps=2, batch=2, split="all",
                    device="cpu", quiet=True)["checkpoint"]
    ae_o = ae_runs["root"] / "one" / "model.safetensors"
    kw = dict(steps=3, batch=4, lr=3e-3, seed=2, split="all", ckpt_every=3, log_every=1, device="cpu", quiet=True)
    p = torchrun("train", "svho", "--dataset", fake_dataset, "--ae-hand", ae_h, "--ae-object", ae_o, "--out",
                 tmp_path / "svho2", "--config", "tiny", "--steps", 3, "--batch", 4, "--lr", 3e-3, "--seed", 2, "--split",
                 "all", "--ckpt-every", 3, "--log-every", 1, "--device", "cpu", "--crop-jitter", 0.1, "--quiet", "--ddp",
                 "--json")
    assert [json.loads(x)["steps"] for x in p.stdout.splitlines()] == [3]     # --json: rank 0's summary alone
    train_svho(fake_dataset, ae_h, ae_o, tmp_path / "svho1", preset="tiny", crop_jitter=0.1, **kw)
    assert_same_losses(tmp_path / "svho1", tmp_path / "svho2", LOSS_KEYS["svho"], rtol=1e-3)
    SVHO.load(tmp_path / "svho2" / "model.safetensors")

    # fresh SDF sample files (600 per frame): rank 0 computes them while rank 1 waits
    p = torchrun("train", "ihoi", "--dataset", fake_dataset, "--out", tmp_path / "ihoi2", "--config", "tiny",
                 "--steps", 3, "--batch", 4, "--lr", 3e-3, "--seed", 2, "--split", "all", "--ckpt-every", 3,
                 "--log-every", 1, "--device", "cpu", "--samples", 600, "--quiet", "--ddp", "--json")
    assert [json.loads(x)["model"] for x in p.stdout.splitlines()] == [str(tmp_path / "ihoi2" / "model.safetensors")]
    train_ihoi(fake_dataset, tmp_path / "ihoi1", preset="tiny", n_samples=600, **kw)
    assert_same_losses(tmp_path / "ihoi1", tmp_path / "ihoi2", LOSS_KEYS["ihoi"], rtol=1e-4)
    _, meta = IHOI.load(tmp_path / "ihoi2" / "model.safetensors")
    assert meta["info"]["ddp"]["rank_divergence"] == 0.0


@pytest.fixture
def hoi(monkeypatch):
    monkeypatch.setattr(cli_main, "COMMAND_MODULES", ["hoi_core.cli.train", "hoi_core.cli.estimate"])
    return lambda *argv: cli_main.main([str(a) for a in argv])


def test_clear_errors(hoi, fake_dataset, tmp_path, monkeypatch, capsys):
    for k in TORCHRUN_ENV:
        monkeypatch.delenv(k, raising=False)
    args = ["train", "ae", "--dataset", fake_dataset, *AE, "--steps", 1, "--quiet", "--ddp"]
    assert hoi(*args, "--batch", 4, "--out", tmp_path / "a") == 2
    err = capsys.readouterr().err
    assert "RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT not set" in err
    assert "launch it with `torchrun --nproc_per_node N -m hoi_core train ... --ddp`" in err
    assert not (tmp_path / "a").exists()
    with pytest.raises(InputError, match="not started by torchrun"):
        train_ae(fake_dataset, "object", tmp_path / "b", preset="tiny", steps=1, ddp=True, quiet=True)
    # a batch that does not split over the processes: refused before any process group is set up
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", str(free_port()))
    assert hoi(*args, "--batch", 3, "--out", tmp_path / "c") == 2
    err = capsys.readouterr().err
    assert "--batch 3: with --ddp it is the global batch and must be divisible by the 2 processes" in err
    assert not (tmp_path / "c").exists()
    assert hoi(*args, "--batch", 4, "--device", "cuda:1", "--out", tmp_path / "d") == 2
    assert "with --ddp each process uses cuda:LOCAL_RANK; pass --device cuda" in capsys.readouterr().err
    # a trainer without data-parallel support says so
    assert hoi("train", "segmenter", "--dataset", fake_dataset, "--out", tmp_path / "e", "--ddp") == 2
    assert "`hoi train segmenter` does not support data-parallel training" in capsys.readouterr().err


def test_world_size_one_is_the_plain_run(fake_dataset, tmp_path, monkeypatch):
    """``--ddp`` under a one-process torchrun environment: a real Gloo group of one, the same model."""
    import torch.distributed as dist
    for k, v in (("RANK", "0"), ("WORLD_SIZE", "1"), ("LOCAL_RANK", "0"), ("MASTER_ADDR", "127.0.0.1"),
                 ("MASTER_PORT", str(free_port()))):
        monkeypatch.setenv(k, v)
    kw = dict(preset="tiny", steps=3, batch=2, lr=3e-3, seed=3, split="all", ckpt_every=3, log_every=1, device="cpu",
              quiet=True, overrides={"n_query": 256, "restart_interval": 2})
    r = train_ae(fake_dataset, "object", tmp_path / "ddp1", ddp=True, **kw)
    assert r["rank"] == 0 and not dist.is_initialized()        # the group is torn down at the end
    train_ae(fake_dataset, "object", tmp_path / "plain", **kw)
    a, b = (load_file(str(tmp_path / r / "model.safetensors")) for r in ("ddp1", "plain"))
    assert all(torch.allclose(a[k], b[k], rtol=1e-5, atol=1e-7) for k in a)
    np.testing.assert_allclose([r["l1"] for r in logs(tmp_path / "ddp1")], [r["l1"] for r in logs(tmp_path / "plain")],
                               rtol=1e-6)
    assert read_header(tmp_path / "ddp1" / "model.safetensors")["info"]["ddp"]["world"] == 1
