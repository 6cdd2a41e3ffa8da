"""``hoi train ihoi``: the iHOI object-SDF network on the project's renders (docs/ihoi.md).

1. Every training frame gets exact object SDF samples in its hand frame once
   (:mod:`hoi_core.data.sdf_samples`, ``frames/<id>/sdf_samples_<n>.npz``: 95 % in the 2 cm band
   around the object, 5 % uniform on the hand grid); missing files are computed at the start. All
   samples are then packed into one in-memory array: no file is decoded per step (the time spent
   reading and cropping views per step is logged as ``data_s``; decoded views are kept in memory).
2. A training sample is a (frame, view) pair; half of the samples add 1 … ``train_views``−1 more views of
   the same frame, so the fused (mean, max) features are seen with several views too.
3. The hand comes from the annotation (``hand_pose``, ``betas``, ``wTh``) with noise, so the model
   does not rely on a perfect hand: each joint angle + U(±``theta_jitter``) rad (clamped to the joint
   limits; iHOI's articulation jitter), and the wrist frame moved by a random rotation (σ
   ``wrist_rot_deg`` per axis) and translation (σ ``wrist_trans`` m per axis) — the crop follows
   that frame and the SDF samples are re-expressed in it, so the network must place the object from
   the image rather than trust the wrist.
4. Augmentation: crop scale/shift jitter (intrinsics follow, as in ``hoi train svho``), colour jitter.

Resume, safetensors checkpoints, ``--device`` and the log come from :mod:`hoi_core.train.common`.

``ddp`` (``torchrun ... train ihoi ... --ddp``, :mod:`hoi_core.train.ddp`): rank 0 computes missing SDF
sample files first; every rank then prepares the whole batch (the same generator draws for views,
noise and jitter) and runs its block; the mask cross-entropy (a mean over the block's valid views,
whose number varies) is rescaled by the block's share of the batch's views and the backbone's
BatchNorm uses whole-batch statistics, so the run equals a one-process run with the same (global)
``batch``.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.train import common
from hoi_core.data.frames import frame_hand, frame_wTh, list_frames, load_view, view_names
from hoi_core.geometry.transforms import random_rotation  # noqa: F401 (its home now; re-exported)


def pack_samples(frames: list[Path], n: int, quiet: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(points (F, n, 3) float32, sdf (F, n) float32): computes missing sample files, then loads all."""
    from hoi_core.data.sdf_samples import load_frame_samples, process_dataset, samples_filename
    rep = process_dataset(frames, n, progress=not quiet)
    if rep["failed"]:
        fid, why = rep["failed"][0]
        raise InputError(f"SDF samples failed for {len(rep['failed'])} frame(s), e.g. {fid}: {why}")
    pts = np.empty((len(frames), n, 3), np.float32)
    sdf = np.empty((len(frames), n), np.float32)
    for i, f in enumerate(frames):
        s = load_frame_samples(Path(f) / samples_filename(n), n)
        pts[i], sdf[i] = s["points"], s["sdf"]
    return pts, sdf


def train_ihoi(dataset, out, preset: str = "cpu", steps: int = 4000, batch: int = 8, lr: float = 5e-4,
               seed: int = 0, split: str | None = "train", resume: bool = False, ckpt_every: int = 200,
               log_every: int = 20, device: str = "auto", backbone: str | None = None,
               overrides: dict | None = None, jitter: float = 0.25, crop_jitter: float = 0.1,
               theta_jitter: float = 0.1, wrist_rot_deg: float = 5.0, wrist_trans: float = 0.01,
               n_samples: int = 20_000, quiet: bool = False, init: str | None = None, ddp: bool = False) -> dict:
    """``ddp``: one process of a torchrun job (``batch`` is the global batch)."""
    from hoi_core.train import ddp as ddp_mod

    for name, v in (("jitter", jitter), ("crop-jitter", crop_jitter), ("theta-jitter", theta_jitter),
                    ("wrist-rot-deg", wrist_rot_deg), ("wrist-trans", wrist_trans)):
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"--{name} {v}: must be a finite number >= 0")
    with ddp_mod.setup(ddp, device, batch, quiet) as ctx:
        r = _train_ihoi(ctx, dataset, out, preset, steps, batch, lr, seed, split, resume, ckpt_every, log_every,
                         backbone, overrides, jitter, crop_jitter, theta_jitter, wrist_rot_deg, wrist_trans,
                         n_samples, quiet or not ctx.is_main, init)
        if ctx.distributed:
            r["rank"] = ctx.rank        # the CLI prints on rank 0 only
        return r


def _train_ihoi(ctx, dataset, out, preset, steps, batch, lr, seed, split, resume, ckpt_every, log_every, backbone,
                overrides, jitter, crop_jitter, theta_jitter, wrist_rot_deg, wrist_trans, n_samples, quiet,
                init) -> dict:
    import torch

    from hoi_core.hand import limits as hand_limits
    from hoi_core.hand.embedding import hand_frame_output
    from hoi_core.hand.model import HandModel
    from hoi_core.models.configs import ihoi_config
    from hoi_core.models.ihoi import IHOI, remap_mask4
    from hoi_core.models.svho import crop_to_grid
    from hoi_core.train.views2d import colour_jitter

    run = common.prepare_run(out, resume, create=ctx.is_main)
    dev = ctx.device
    torch.manual_seed(seed)
    info0: dict = {}
    if resume:
        model, meta = IHOI.load(run / common.MODEL)
        info0 = meta.get("info", {})
    elif init:
        if overrides or backbone:
            raise InputError("--init takes the config and weights from its checkpoint; drop --set/--backbone")
        model, _ = IHOI.load(init)
        info0 = {"init": str(init)}
    else:
        model = IHOI(ihoi_config(preset, **(overrides or {})))
        if backbone:
            from hoi_core.models.resnet import load_torchvision_file
            load_torchvision_file(model.backbone, backbone)
    cfg = model.cfg
    datasets = [dataset] if isinstance(dataset, (str, Path)) else list(dataset)
    frames = [f for d in datasets for f in list_frames(d, split)]
    if not frames:
        raise InputError(f"--dataset {', '.join(map(str, datasets))}: no frames in split {split!r}")
    t0 = time.perf_counter()
    if ctx.is_main:                  # rank 0 writes the missing sample files, the others then read them
        pts_all, sdf_all = pack_samples(frames, n_samples, quiet)
    ctx.barrier()
    if not ctx.is_main:
        pts_all, sdf_all = pack_samples(frames, n_samples, True)
    hands = [frame_hand(f) for f in frames]
    wThs = [frame_wTh(f) for f in frames]
    views = [view_names(f) for f in frames]
    samples = [(i, v) for i, vs in enumerate(views) for v in vs]
    if not samples:
        raise InputError(f"--dataset {', '.join(map(str, datasets))}: frames have no views")
    if not quiet:
        print(f"{len(frames)} frames, {len(samples)} views; SDF samples packed in "
              f"{time.perf_counter() - t0:.1f} s ({pts_all.nbytes / 2**20:.0f} MB)", flush=True)
    hand_models = {s: HandModel.builtin(s) for s in sorted({h["side"] for h in hands})}
    model.to(dev).train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, model)
    net = ctx.wrap(model, unused=True)        # backbone stages past the sampled feature layers get no gradient
    prog = common.Progress(run, steps, step, batch, log_every, quiet, reduce=ctx.mean if ctx.distributed else None,
                           write=ctx.is_main)
    info = {"dataset": [str(Path(d).resolve()) for d in datasets], "split": split, "n_frames": len(frames),
            "n_views": len(samples), "n_samples": n_samples, "seed": seed, "lr": lr, "batch": batch,
            "device": str(dev), "jitter": jitter, "crop_jitter": crop_jitter, "theta_jitter": theta_jitter,
            "wrist_rot_deg": wrist_rot_deg, "wrist_trans": wrist_trans, "hand_source": "annotation+noise",
            "backbone_init": backbone or info0.get("backbone_init") or "scratch",
            **({"init": info0["init"]} if "init" in info0 else {})}
    t_start = time.perf_counter()
    S = cfg.image_size
    cache: dict = {}

    def save(step_now: int, extra: dict):
        copy.deepcopy(model).to("cpu").save(run / common.MODEL, info={
            **info, "step": step_now, "train_s": round(time.perf_counter() - t_start + info0.get("train_s", 0), 1),
            **extra})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen,
                                {"order": [int(i) for i in order], "pos": pos}, model)

    while step < steps:
        td = time.perf_counter()
        idx, order, pos = common.draw(rng, order, pos, len(samples), batch)
        items = [samples[i] for i in idx]
        V = 1
        groups = []
        for fi, v0 in items:
            others = [v for v in views[fi] if v != v0]
            k = 1 if (cfg.train_views < 2 or not others or rng.random() < 0.5) else \
                int(rng.integers(2, min(cfg.train_views, len(others) + 1) + 1))
            groups.append([v0] + list(rng.choice(others, k - 1, replace=False)) if k > 1 else [v0])
            V = max(V, k)
        B = len(items)
        imgs = np.zeros((B, V, 3, S, S), np.float32)
        Ks = np.tile(np.eye(3), (B, V, 1, 1))
        cThs = np.tile(np.eye(4), (B, V, 1, 1))
        cThs[..., 2, 3] = 1.0
        valid = np.zeros((B, V), bool)
        masks = np.zeros((B, V, S, S), np.int64)
        pts = np.empty((B, cfg.n_points, 3), np.float32)
        sdf = np.empty((B, cfg.n_points), np.float32)
        poses = np.empty((B, 45))
        betas = np.empty((B, 10))
        sides = []
        for b, ((fi, _), group) in enumerate(zip(items, groups)):
            d = np.eye(4)                                 # h T h' (the jittered wrist frame)
            if wrist_rot_deg > 0:
                d[:3, :3] = random_rotation(rng, np.deg2rad(wrist_rot_deg))
            d[:3, 3] = rng.normal(size=3) * wrist_trans
            wTh = wThs[fi] @ d
            hd = np.linalg.inv(d)
            sel = rng.integers(0, n_samples, cfg.n_points)
            pts[b] = pts_all[fi, sel] @ hd[:3, :3].T.astype(np.float32) + hd[:3, 3].astype(np.float32)
            sdf[b] = sdf_all[fi, sel]
            h = hands[fi]
            poses[b] = hand_limits.clamp(h["hand_pose"] + rng.uniform(-theta_jitter, theta_jitter, 45), h["side"])
            betas[b] = h["betas"]
            sides.append(h["side"])
            for j, vname in enumerate(group):
                vd = cache.get((fi, vname))
                if vd is None:       # decoded once: a view is read ~10 times in a CPU run
                    vd = cache[(fi, vname)] = load_view(frames[fi], vname, with_mask=True)
                margin, shift = 1.05, (0.0, 0.0)
                if crop_jitter > 0:
                    margin = 1.05 * (1.0 + rng.uniform(-0.5, 1.0) * crop_jitter)
                    shift = tuple(rng.uniform(-crop_jitter, crop_jitter, 2))
                cTh = vd.cTw @ wTh
                img, Kc, m = crop_to_grid(vd.image, vd.K, cTh, S, cfg.grid_center, cfg.grid_side, mask=vd.mask,
                                          where=f"{frames[fi]}/views/{vname}", margin=margin, shift=shift,
                                          remap=remap_mask4)
                imgs[b, j], Ks[b, j], cThs[b, j], masks[b, j], valid[b, j] = img, Kc, cTh, m, True
        img_t = torch.from_numpy(imgs)
        if jitter > 0:       # on the CPU, where the generator is (then moved)
            img_t = colour_jitter(img_t.flatten(0, 1), gen, jitter).view_as(img_t)
        sh = ctx.shard       # this rank's block of the prepared batch (all of it in one process)
        img_t = sh(img_t).to(dev)
        pts_t = torch.from_numpy(sh(pts)).to(dev)
        pose_t = torch.from_numpy(sh(poses)).float().to(dev)
        betas, sides, valid = sh(betas), sh(sides), sh(valid)
        hand = None
        if cfg.embed == "joints":
            outs = []
            for b in range(len(sides)):   # one side per sample (every hand of a batch is usually right)
                hm = hand_models[sides[b]].to(dev)
                outs.append(hand_frame_output(hm, pose_t[b:b + 1], torch.from_numpy(betas[b:b + 1]).float().to(dev)))
            hand = _stack_outputs(outs)
        t_data = time.perf_counter() - td
        out_d = net(img_t, torch.from_numpy(sh(Ks)).float().to(dev), torch.from_numpy(sh(cThs)).float().to(dev),
                    torch.from_numpy(valid).to(dev), pts_t, hand=hand, hand_pose=pose_t)
        targets = (out_d, torch.from_numpy(sh(sdf)).to(dev), torch.from_numpy(sh(masks)).flatten(0, 1).to(dev))
        loss, logs = ddp_loss(ctx, model, *targets, n_views=int(valid.sum())) if ctx.distributed \
            else model.loss(*targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        logs["data_s"] = t_data
        prog.update(step, logs)
        if step % ckpt_every == 0 or step == steps:
            ctx.on_main(save, step, ctx.checkpoint_info(model))
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL)}


def ddp_loss(ctx, model, out: dict, sdf_gt, masks, n_views: int):
    """``IHOI.loss`` for one rank's block of a data-parallel batch: the SDF L1 and the sign accuracy are
    means over equal blocks; the mask CE is a mean over the block's ``n_views`` valid views, rescaled
    by the block's share of the batch's views (:meth:`hoi_core.train.ddp.Context.share`), so that DDP's
    average over ranks is the whole batch's loss and gradient (and the averaged logs its values)."""
    import torch
    import torch.nn.functional as F

    cfg = model.cfg
    t = cfg.trunc
    l_sdf = (out["sdf"] / t - sdf_gt.clamp(-t, t) / t).abs().mean()
    total, logs = l_sdf, {"l1_sdf": float(l_sdf.detach())}
    if masks is not None and cfg.mask_weight > 0:
        l_m = F.cross_entropy(out["mask_logits"], masks[out["views"]]) * ctx.share(n_views)
        total = total + cfg.mask_weight * l_m
        logs["ce_mask"] = float(l_m.detach())
    with torch.no_grad():
        logs["sign_acc"] = float(((out["sdf"] < 0) == (sdf_gt < 0)).float().mean())
    return total, logs


def _stack_outputs(outs):
    import torch

    from hoi_core.hand.model import HandOutput
    return HandOutput(*(torch.cat([getattr(o, k) for o in outs]) for k in
                        ("vertices", "joints", "joints16", "transforms", "full_pose")))
