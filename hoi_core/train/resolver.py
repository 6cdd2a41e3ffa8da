"""Train the hull resolver (``hoi train resolver``) on hull banks (:mod:`hoi_core.train.hull_bank`).

Every bank shard is loaded into memory once (float16). A step draws ``batch`` samples (a seeded
permutation, epoch after epoch), cuts one random ``crop``³ block from each — centred, with probability
``focus``, on a random voxel of the hull or of the object (else anywhere) — and takes one Adam step on
:func:`hoi_core.models.resolver.loss_terms` (surface-weighted L1 on TSDF / trunc + occupancy BCE). No
flips or rotations: the hand frame is chiral and the input channels are tied to its axes. The
learning rate follows a cosine from ``lr`` to ``lr / 10`` over ``steps`` (a function of the step only,
so resuming needs no scheduler state).

The last ``val`` samples of the bank(s) are held out; at every checkpoint the model runs on their whole
64³ grids and ``log.jsonl`` gets a line with the validation L1, the occupancy IoU of the prediction
(at level 0 and at the calibrated level) and of the hull alone (the resolver must beat the hull it
starts from). The calibrated level (:func:`hoi_core.models.resolver.calibrate_level`) is stored in the
checkpoint's config (``level``) and used by :func:`hoi_core.models.resolver.resolve`.

Run folder (hoi_core/train/common.py): ``model.safetensors`` (kind ``resolver``), ``train_state.safetensors``,
``log.jsonl``; ``resume`` continues exactly (same data order, RNG states and model).
"""
from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.train import common


def _crop_starts(n: int, crop: int, res: int, x: np.ndarray, y: np.ndarray, rng: np.random.Generator,
                 focus: float) -> np.ndarray:
    """(n, 3) crop corners; ``x``/``y`` are the selected samples' inputs and targets."""
    out = np.zeros((n, 3), np.int64)
    hi = res - crop
    for b in range(n):
        c = None
        if rng.random() < focus:
            interest = (x[b, 4] > 0.5) | (y[b] < 0)
            idx = np.flatnonzero(interest)
            if len(idx):
                c = np.array(np.unravel_index(idx[int(rng.integers(len(idx)))], (res,) * 3))
                c = c + rng.integers(-crop // 4, crop // 4 + 1, size=3)
        if c is None:
            out[b] = rng.integers(0, hi + 1, size=3)
        else:
            out[b] = np.clip(c - crop // 2, 0, hi)
    return out


def train_resolver(bank_dirs, out, preset: str = "cpu", steps: int = 1000, batch: int = 4, lr: float = 2e-3,
                   seed: int = 0, resume: bool = False, ckpt_every: int = 100, log_every: int = 10,
                   device: str = "auto", quiet: bool = False, overrides: dict | None = None, val: int = 16,
                   focus: float = 0.8, max_samples: int | None = None) -> dict:
    """Train (or resume) a resolver; returns {"run", "step", "checkpoint", "val"} (last validation)."""
    import torch

    from hoi_core.models.checkpoint import load_checkpoint
    from hoi_core.models.resolver import Resolver, config_dict, loss_terms, resolver_config
    from hoi_core.train.hull_bank import load_bank

    if steps < 1 or batch < 1:
        raise InputError("--steps and --batch must be positive")
    if ckpt_every < 1 or log_every < 1:
        raise InputError("--ckpt-every and --log-every must be positive")
    if not 0.0 <= focus <= 1.0:
        raise InputError(f"focus must be in [0, 1], got {focus}")
    banks = [bank_dirs] if isinstance(bank_dirs, (str, Path)) else list(bank_dirs)
    if not banks:
        raise InputError("--bank: give at least one hull bank")
    run = common.prepare_run(out, resume)
    dev = common.resolve_device(device)
    data = load_bank(banks, max_samples)
    X, Y = data["x"], data["y"]
    res = int(data["res"])
    n_all = len(X)
    n_val = min(int(val), max(0, n_all - 1)) if val else 0
    n_train = n_all - n_val
    if n_train < 1:
        raise InputError(f"--bank: {n_all} samples, not enough to train")
    if resume:
        meta, tensors = load_checkpoint(run / common.MODEL, kind="resolver")
        model = Resolver.from_tensors(meta["config"], tensors, where=str(run / common.MODEL))
    else:
        import dataclasses

        from hoi_core.estimate.hull import HullParams

        cfg = resolver_config(preset, overrides)
        # the hull parameters the bank's hulls were made with (banks record them; older ones: defaults)
        cfg.hull_params = data.get("hull_params") or dataclasses.asdict(HullParams())
        model = Resolver(cfg)
    cfg = model.cfg
    if cfg.res != res:
        raise InputError(f"--bank: grids are {res}³ but the resolver config has res {cfg.res}")
    if cfg.crop > res:
        raise InputError(f"crop {cfg.crop} is larger than the grid ({res})")
    model.to(dev).train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, model)
    info = {"bank": [str(Path(b).resolve()) for b in banks], "n_train": n_train, "n_val": n_val, "seed": seed,
            "lr": lr, "batch": batch, "steps": steps, "focus": focus, "device": str(dev),
            "n_parameters": model.n_parameters()}
    prog = common.Progress(run, steps, step, batch, log_every, quiet)
    t_start = time.perf_counter()
    last_val: dict = {}

    def validate() -> dict:
        """Whole-grid validation; also calibrates ``cfg.level`` (the iso-level with the best IoU)."""
        from hoi_core.models.resolver import calibrate_level

        if not n_val:
            return {}
        model.eval()
        l1s, preds, targets, iou_h = [], [], [], []
        with torch.no_grad():
            for i in range(n_train, n_all):
                x = torch.from_numpy(X[i:i + 1].astype(np.float32)).to(dev)
                t = Y[i].astype(np.float32)
                pred = torch.tanh(model(x))[0].cpu().numpy()
                l1s.append(float(np.abs(pred - np.clip(t, -1, 1)).mean()))
                preds.append(pred)
                targets.append(t)
                gt, h = t < 0, X[i, 4] > 0.5
                u = (h | gt).sum()
                iou_h.append(float((h & gt).sum() / u) if u else 1.0)
        model.train()
        level, ious = calibrate_level(preds, targets)
        cfg.level = float(level)
        return {"val_l1": float(np.mean(l1s)), "val_iou": ious[0.0], "val_iou_level": ious[level],
                "level": float(level), "val_iou_hull": float(np.mean(iou_h))}

    def save(step_now: int):
        nonlocal last_val
        last_val = validate()
        if last_val:
            with open(run / common.LOG, "a") as fh:
                fh.write(json.dumps({"step": step_now, **last_val}) + "\n")
            if not quiet:
                print(f"step {step_now}: val L1 {last_val['val_l1']:.4f}  IoU {last_val['val_iou']:.3f}, "
                      f"{last_val['val_iou_level']:.3f} at level {last_val['level']:+.2f} "
                      f"(hull alone {last_val['val_iou_hull']:.3f})", flush=True)
        snap = model if dev.type == "cpu" else copy.deepcopy(model).to("cpu")
        snap.save(run / common.MODEL, info={**info, "step": step_now, **last_val,
                                             "train_s": round(time.perf_counter() - t_start, 1)})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen,
                                {"order": [int(i) for i in order], "pos": pos, "config": config_dict(cfg)}, model)

    crop = cfg.crop
    while step < steps:
        idx, order, pos = common.draw(rng, order, pos, n_train, batch)
        xb, yb = X[idx], Y[idx]
        starts = _crop_starts(batch, crop, res, xb, yb, rng, focus)
        xs = np.stack([xb[b][:, s[0]:s[0] + crop, s[1]:s[1] + crop, s[2]:s[2] + crop] for b, s in enumerate(starts)])
        ys = np.stack([yb[b][s[0]:s[0] + crop, s[1]:s[1] + crop, s[2]:s[2] + crop] for b, s in enumerate(starts)])
        x = torch.from_numpy(xs.astype(np.float32)).to(dev)
        t = torch.from_numpy(ys.astype(np.float32)).to(dev)
        cur = lr * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * step / steps)))
        for g in opt.param_groups:
            g["lr"] = cur
        terms = loss_terms(cfg, model(x), t)
        opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        opt.step()
        step += 1
        prog.update(step, {"loss": float(terms["loss"].detach()), "l1": float(terms["l1"]), "bce": float(terms["bce"])})
        if step % ckpt_every == 0 or step == steps:
            save(step)
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL), "val": last_val}
