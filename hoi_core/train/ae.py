"""Training the P-VQ-VAE on one part's TSDFs (``hoi train ae --dataset DIR --part hand|object``).

Each step: ``batch`` TSDF grids (frames drawn by a seeded numpy generator, a fresh permutation per
epoch), ``n_query`` query voxels per grid (half from the truncation band), loss Eq. 2, Adam, then the
dead-code restart check. Every ``ckpt_every`` steps (and at the end) the run folder gets an atomic
``model.safetensors`` (empty-space code moved to index 0) and ``train_state.safetensors``; ``--resume``
continues from them bit-for-bit in the sampling order.

``ddp`` (``torchrun ... train ae ... --ddp``, :mod:`hoi_core.train.ddp`): every rank prepares the whole
batch (grids and query points, the same generator draws) and runs its block of it; the codebook usage
counts are summed over ranks every step and the dead-code restart draws its rows from the
all-gathered latents of the whole batch, so every rank restarts the same codes with the same vectors
— the run equals a one-process run with the same (global) ``batch``.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.train import common
from hoi_core.data.frames import PARTS, frames_with_sdf, load_sdf
from hoi_core.models.checkpoint import load_init_ae  # noqa: F401 (its home now; re-exported)


def train_ae(dataset, part: str, out, preset: str = "cpu", steps: int = 2000, batch: int = 8,
             lr: float = 1e-3, seed: int = 0, split: str | None = "train", resume: bool = False,
             ckpt_every: int = 200, log_every: int = 20, device: str = "auto", overrides: dict | None = None,
             quiet: bool = False, init: str | None = None, ddp: bool = False) -> dict:
    """``init``: start from the weights of a P-VQ-VAE checkpoint, or of the ``part`` autoencoder inside
    an SVHO checkpoint (fine-tuning; the config comes from it, ``preset``/``overrides`` are ignored).
    ``ddp``: one process of a torchrun job (``batch`` is the global batch)."""
    from hoi_core.train import ddp as ddp_mod

    if part not in PARTS:
        raise InputError(f"--part {part!r}: choose hand or object")
    if steps < 1 or batch < 1:
        raise InputError("--steps and --batch must be positive")
    with ddp_mod.setup(ddp, device, batch, quiet) as ctx:
        r = _train_ae(ctx, dataset, part, out, preset, steps, batch, lr, seed, split, resume, ckpt_every,
                      log_every, overrides, quiet or not ctx.is_main, init)
        if ctx.distributed:
            r["rank"] = ctx.rank        # the CLI prints on rank 0 only
        return r


def _train_ae(ctx, dataset, part, out, preset, steps, batch, lr, seed, split, resume, ckpt_every, log_every,
              overrides, quiet, init) -> dict:
    import torch

    from hoi_core.models.configs import pvqvae_config
    from hoi_core.models.pvqvae import PVQVAE, sample_queries

    run = common.prepare_run(out, resume, create=ctx.is_main)
    dev = ctx.device
    torch.manual_seed(seed)
    if resume:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(run / common.MODEL, kind="pvqvae")
        model = PVQVAE.from_tensors(meta["config"], tensors, where=str(run / common.MODEL)).train()
        part = meta["info"].get("part", part)
    elif init:
        if overrides:
            raise InputError("--init takes the config from its checkpoint; drop --set")
        model = load_init_ae(init, part).train()
    else:
        model = PVQVAE(pvqvae_config(preset, **(overrides or {}))).train()
    cfg = model.cfg
    datasets = [dataset] if isinstance(dataset, (str, Path)) else list(dataset)
    frames = frames_with_sdf(datasets, cfg.res, split)
    model.to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, model)
    net = ctx.wrap(model, "loss")
    prog = common.Progress(run, steps, step, batch, log_every, quiet, reduce=ctx.mean if ctx.distributed else None,
                           write=ctx.is_main)
    info = {"part": part, "dataset": [str(Path(d).resolve()) for d in datasets], "split": split, "n_frames": len(frames),
            "seed": seed, "lr": lr, "batch": batch, "device": str(dev),
            **({"init": str(init)} if init else {})}
    t_start = time.perf_counter()

    def save(step_now: int, extra: dict):
        # the saved copy has its empty-space code at index 0; the training model (and Adam's
        # per-row state) is left as it is
        snap = copy.deepcopy(model).to("cpu")
        snap.canonicalise_empty_code()
        snap.save(run / common.MODEL, info={**info, "step": step_now,
                                             "n_restarts": int(model.quantizer.n_restarts),
                                             "train_s": round(time.perf_counter() - t_start, 1), **extra})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen,
                                {"order": [int(i) for i in order], "pos": pos, "part": part}, model)

    while step < steps:
        idx, order, pos = common.draw(rng, order, pos, len(frames), batch)
        grids = np.stack([load_sdf(frames[i], cfg.res, part) for i in idx])
        x = model.normalise(torch.from_numpy(grids))
        pts, gt = sample_queries(x, cfg.n_query, cfg.near_frac, generator=gen)
        x, pts, gt = ctx.shard(x), ctx.shard(pts), ctx.shard(gt)      # this rank's block (all of it in one process)
        usage0 = model.quantizer.usage.clone() if ctx.distributed else None
        loss, logs, flat = net(x.to(dev), pts.to(dev), gt.to(dev))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        flat = flat.detach()
        if ctx.distributed:
            flat = sync_quantizer(ctx, model.quantizer, usage0, flat)
        logs["restarted"] = model.quantizer.step_restart(flat.cpu(), generator=gen)
        step += 1
        prog.update(step, logs)
        if step % ckpt_every == 0 or step == steps:
            ctx.on_main(save, step, ctx.checkpoint_info(model))
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL)}


def sync_quantizer(ctx, quantizer, usage0, flat):
    """After a data-parallel step: the codebook usage counts of the whole batch on every rank (this
    step's counts summed over ranks; integers, so exact), and — at a restart check — the latents of the
    whole batch (all-gathered in rank order, i.e. batch order), from which every rank then restarts the
    same dead codes with the same generator draws. Returns the latents ``step_restart`` gets."""
    delta = quantizer.usage - usage0
    ctx.all_sum(delta)
    quantizer.usage.copy_(usage0 + delta)
    if int(quantizer.since_check) + 1 >= int(quantizer.interval):     # step_restart checks this step
        return ctx.gather(flat)
    return flat
