"""Training the G-HOP prior (docs/ghop.md) on grasp banks (:mod:`hoi_core.train.grasp_bank`), in two stages:

1. ``hoi train ghop-ae --bank DIR --out RUN``: the object autoencoder (:class:`hoi_core.models.ghop.ObjectAE`)
   on the banks' object TSDFs (weighted L1 in units of the truncation + KL 1e-6);
2. ``hoi train ghop --bank DIR --ae RUN/model.safetensors --out RUN2``: the denoiser on interaction grids
   built on the fly, the autoencoder frozen. Each sample is jittered: the articulation by U(±``theta_jitter``)
   rad per joint angle (clamped to the joint limits), the object by a N(0, ``object_jitter``²) translation
   (the TSDF resampled trilinearly). The latents' scale (1 / their standard deviation over up to 512 training
   samples) is measured once at the start and stored in the config. The checkpoint (``kind "ghop"``) holds
   the exponential moving average of the denoiser's weights (decay ``min(ema, (1 + step) / (10 + step))``)
   and the autoencoder, so one file samples; the raw weights live in the training state, and ``--resume``
   continues bit for bit.

Run folders are those of :mod:`hoi_core.train.common` (model.safetensors, train_state.safetensors, log.jsonl).
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.train import common


def _samples(banks, limit=None):
    from hoi_core.train.grasp_bank import load_samples

    banks = [banks] if isinstance(banks, (str, Path)) else list(banks)
    if not banks:
        raise InputError("--bank: give at least one grasp bank (hoi dataset grasp-bank)")
    return banks, load_samples(banks, limit=limit)


def _start(banks, limit, out, resume: bool, device: str, seed: int):
    """(banks, samples, run folder, device) of a G-HOP training run, torch seeded."""
    import torch

    banks, data = _samples(banks, limit)
    run = common.prepare_run(out, resume)
    dev = common.resolve_device(device)
    torch.manual_seed(seed)
    return banks, data, run, dev


def _check_res(cfg, data, where: str):
    if data.res != cfg.res:
        raise InputError(f"{where}: the banks' grids are {data.res}³, the config wants {cfg.res}³ "
                         f"(--set res={data.res} latent_res={data.res // 4}, or make a bank with --res {cfg.res})")


def train_ghop_ae(banks, out, preset: str = "cpu", steps: int = 1500, batch: int = 8, lr: float = 1e-3,
                  seed: int = 0, resume: bool = False, ckpt_every: int = 200, log_every: int = 20,
                  device: str = "auto", overrides: dict | None = None, quiet: bool = False,
                  limit: int | None = None) -> dict:
    import torch

    from hoi_core.models.checkpoint import load_checkpoint
    from hoi_core.models.ghop import ObjectAE, ghop_config, save_ae

    banks, data, run, dev = _start(banks, limit, out, resume, device, seed)
    if resume:
        meta, _ = load_checkpoint(run / common.MODEL, kind="ghop-ae")
        cfg = ghop_config(meta["config"])
    else:
        cfg = ghop_config(preset, **(overrides or {}))
    _check_res(cfg, data, "--bank")
    ae = ObjectAE(cfg).to(dev).train()
    opt = torch.optim.Adam(ae.parameters(), lr=lr)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, ae)
    prog = common.Progress(run, steps, step, batch, log_every, quiet)
    info = {"banks": [str(Path(b).resolve()) for b in banks], "n_samples": len(data), "seed": seed, "lr": lr,
            "batch": batch, "device": str(dev)}
    t0 = time.perf_counter()

    def save(step_now):
        save_ae(copy.deepcopy(ae).to("cpu").eval(), run / common.MODEL,
                info={**info, "step": step_now, "train_s": round(time.perf_counter() - t0, 1)})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen, {"order": order, "pos": pos}, ae)

    while step < steps:
        idx, order, pos = common.draw(rng, order, pos, len(data), batch)
        x = torch.from_numpy(data.object_tsdf[idx].astype(np.float32) / cfg.trunc).clamp(-1, 1)[:, None].to(dev)
        loss, logs = ae.loss(x, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        prog.update(step, logs)
        if step % ckpt_every == 0 or step == steps:
            save(step)
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL)}


def jitter_tsdf(tsdf, shift_m, grid_side: float):
    """Translate TSDFs (B, R, R, R) by ``shift_m`` (B, 3) metres (trilinear resampling, border values outside)."""
    import torch
    import torch.nn.functional as F

    B, R = tsdf.shape[0], tsdf.shape[1]
    c = (torch.arange(R, dtype=tsdf.dtype) + 0.5) / R * 2 - 1
    X, Y, Z = torch.meshgrid(c, c, c, indexing="ij")
    pts = torch.stack([X, Y, Z], -1)[None] - (shift_m.to(tsdf.dtype) / (grid_side / 2))[:, None, None, None]
    g = pts[..., [2, 1, 0]]                      # grid_sample wants (z, y, x) for a (B, C, X, Y, Z) volume
    return F.grid_sample(tsdf[:, None], g, mode="bilinear", padding_mode="border", align_corners=False)[:, 0]


def latent_scale(ae, data, cfg, n: int = 512, batch: int = 16, device="cpu") -> float:
    """1 / the standard deviation of the autoencoder's latents over (up to) ``n`` training samples."""
    import torch

    idx = np.linspace(0, len(data) - 1, min(n, len(data))).astype(int)
    zs = []
    with torch.no_grad():
        for i in range(0, len(idx), batch):
            x = torch.from_numpy(data.object_tsdf[idx[i:i + batch]].astype(np.float32) / cfg.trunc).clamp(-1, 1)
            zs.append(ae.encode(x[:, None].to(device)).cpu())
    s = float(torch.cat(zs).std())
    if not (np.isfinite(s) and s > 1e-8):
        raise InputError(f"the autoencoder's latents have standard deviation {s}: retrain it")
    return 1.0 / s


def batch_grids(model, data, idx, rng: np.random.Generator, theta_jitter: float, object_jitter: float, device="cpu"):
    """The interaction grids (B, C, L³) and categories (B,) of samples ``idx``, jittered."""
    import torch

    from hoi_core.hand import limits

    cfg = model.cfg
    tsdf = torch.from_numpy(data.object_tsdf[idx].astype(np.float32))
    if object_jitter > 0:
        tsdf = jitter_tsdf(tsdf, torch.from_numpy(rng.normal(0.0, object_jitter, (len(idx), 3))), cfg.grid_side)
    pose = data.hand_pose[idx].astype(np.float64)
    if theta_jitter > 0:
        pose = limits.clamp(pose + rng.uniform(-theta_jitter, theta_jitter, pose.shape))
    with torch.no_grad():
        z = model.encode_object(tsdf.to(device))
        h = model.hand_field(torch.from_numpy(np.asarray(pose, np.float32)),
                             torch.from_numpy(data.betas[idx].astype(np.float32)))
    return torch.cat([z, h.to(z)], 1), torch.from_numpy(data.category[idx]).to(device)


def train_ghop(banks, ae_path, out, steps: int = 3000, batch: int = 8, lr: float = 2e-4, seed: int = 0,
               resume: bool = False, ckpt_every: int = 200, log_every: int = 20, device: str = "auto",
               overrides: dict | None = None, quiet: bool = False, theta_jitter: float = 0.05,
               object_jitter: float = 0.003, ema: float = 0.999, limit: int | None = None) -> dict:
    import dataclasses

    import torch

    from hoi_core.models.checkpoint import load_checkpoint
    from hoi_core.models.configs import to_dict
    from hoi_core.models.ghop import GHOP, ghop_config, load_ae

    banks, data, run, dev = _start(banks, limit, out, resume, device, seed)
    if resume:
        meta, tensors = load_checkpoint(run / common.MODEL, kind="ghop")
        cfg = ghop_config(meta["config"])
        model = GHOP(cfg)
        ae_info = meta["info"].get("ae", {})
    else:
        if not ae_path:
            raise InputError("--ae: give the object autoencoder (model.safetensors of `hoi train ghop-ae`)")
        ae, ae_meta = load_ae(ae_path)
        ae_cfg = to_dict(ae.cfg)
        over = dict(overrides or {})
        bad = [k for k in over if k in ("res", "latent_res", "z_channels", "ae_channels", "trunc", "grid_center",
                                         "grid_side", "latent_scale")]
        if bad:
            raise InputError(f"--set {', '.join(bad)}: fixed by the autoencoder {ae_path}")
        _check_res(ae.cfg, data, "--bank")
        cfg = ghop_config({**ae_cfg, **over})
        cfg = dataclasses.replace(cfg, latent_scale=latent_scale(ae.to(dev), data, cfg, device=dev)).validate()
        model = GHOP(cfg, ae=ae)
        ae_info = {"path": str(Path(ae_path).resolve()), "step": ae_meta["info"].get("step")}
    _check_res(cfg, data, "--bank")
    model.to(dev)
    model.ae.eval().requires_grad_(False)
    model.unet.train()
    opt = torch.optim.AdamW(model.unet.parameters(), lr=lr, weight_decay=0.01)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, model.unet)
    avg = copy.deepcopy(model.unet).eval().requires_grad_(False)
    if resume:
        avg.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("unet.")})
        model.ae.load_state_dict({k[3:]: v for k, v in tensors.items() if k.startswith("ae.")})
    prog = common.Progress(run, steps, step, batch, log_every, quiet)
    counts = np.bincount(data.category, minlength=cfg.n_categories)
    from hoi_core.objects import CATEGORIES
    info = {"banks": [str(Path(b).resolve()) for b in banks], "n_samples": len(data), "n_grasps_total": data.total,
            "category_counts": {c: int(counts[i]) for i, c in enumerate(CATEGORIES) if counts[i]},
            "seed": seed, "lr": lr, "batch": batch, "device": str(dev), "theta_jitter": theta_jitter,
            "object_jitter": object_jitter, "ema": ema, "ae": ae_info}
    t0 = time.perf_counter()

    def save(step_now):
        snap = GHOP(cfg, ae=copy.deepcopy(model.ae).to("cpu"))
        snap.unet.load_state_dict({k: v.to("cpu") for k, v in avg.state_dict().items()})
        snap.save(run / common.MODEL, info={**info, "step": step_now, "train_s": round(time.perf_counter() - t0, 1)})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen, {"order": order, "pos": pos}, model.unet)

    while step < steps:
        idx, order, pos = common.draw(rng, order, pos, len(data), batch)
        x0, cat = batch_grids(model, data, idx, rng, theta_jitter, object_jitter, dev)
        loss, logs = model.loss(x0, cat, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.unet.parameters(), 1.0)
        opt.step()
        step += 1
        d = min(ema, (1 + step) / (10 + step))
        with torch.no_grad():
            for pa, pm in zip(avg.parameters(), model.unet.parameters()):
                pa.mul_(d).add_(pm.detach(), alpha=1 - d)
        prog.update(step, logs)
        if step % ckpt_every == 0 or step == steps:
            save(step)
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL)}
