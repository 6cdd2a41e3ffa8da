"""Single-view training of the SVHO classifier (``hoi train svho``), SVHO §3.2.

1. The two trained autoencoders (``--ae-hand``, ``--ae-object``) are loaded, their empty-space codes
   moved to index 0, and run over every training frame's TSDFs: the targets Z_h, Z_o (n³ indices).
2. Every (frame, view) pair is one sample: the view's RGB and mask are cropped around the projected
   hand-frame grid (``cTh = cTw @ wTh`` from the ground-truth hand pose) and resized to the model's
   ``image_size``; a seeded brightness/contrast jitter is applied.
3. Loss: weighted CE (empty index 0.25, others 0.75) for hand and object + ``mask_weight`` × mask CE.

The checkpoint embeds both autoencoders, so ``hoi reconstruct`` needs only the SVHO file.

``ddp`` (``torchrun ... train svho ... --ddp``, :mod:`hoi_core.train.ddp`): every rank encodes the
targets and prepares the whole batch (crops, jitter: the same generator draws), then runs its block;
the class-weighted cross-entropies are normalised by the whole batch's weight sum
(:func:`ddp_loss`) and the backbone's BatchNorm uses whole-batch statistics, so the run equals a
one-process run with the same (global) ``batch``.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.train import common
from hoi_core.data.frames import frame_wTh, frames_with_sdf, load_sdf, load_view, view_names


def load_ae_for_svho(path):
    from hoi_core.models.pvqvae import PVQVAE
    ae, meta = PVQVAE.load(path)
    ae.canonicalise_empty_code()
    return ae, meta


def encode_targets(ae, frames, part: str, batch: int = 8) -> np.ndarray:
    import torch
    out = []
    for i in range(0, len(frames), batch):
        g = torch.from_numpy(np.stack([load_sdf(f, ae.cfg.res, part) for f in frames[i:i + batch]]))
        out.append(ae.encode_indices(g).numpy().astype(np.int64))
    return np.concatenate(out)


def prepare_sample(frame: Path, view: str, size: int, center, side, wTh=None, with_mask: bool = True,
                   margin: float = 1.05, shift=(0.0, 0.0)):
    """(image (3,S,S) float32, K_crop (3,3), cTh (4,4), mask (S,S) int64 | None) for one view."""
    from hoi_core.models.svho import crop_to_grid
    v = load_view(frame, view, with_mask=with_mask)
    wTh = frame_wTh(frame) if wTh is None else wTh
    cTh = v.cTw @ wTh
    img, Kc, m = crop_to_grid(v.image, v.K, cTh, size, center, side, mask=v.mask,
                              where=f"{frame}/views/{view}", margin=margin, shift=shift)
    return img, Kc, cTh, m


def train_svho(dataset, ae_hand, ae_object, out, preset: str = "cpu", steps: int = 2000, batch: int = 8,
               lr: float = 1e-3, seed: int = 0, split: str | None = "train", resume: bool = False,
               ckpt_every: int = 200, log_every: int = 20, device: str = "auto", backbone: str | None = None,
               overrides: dict | None = None, jitter: float = 0.15, crop_jitter: float = 0.0,
               quiet: bool = False, init: str | None = None, ddp: bool = False) -> dict:
    """``init``: start the backbone, pixel-aligned features and heads from an SVHO checkpoint
    (fine-tuning; its config is used) with the autoencoders of ``ae_hand``/``ae_object``; the codebooks
    should descend from the ones it was trained with (e.g. autoencoders fine-tuned with
    ``hoi train ae --init`` from it), or its logits mean other codes.
    ``ddp``: one process of a torchrun job (``batch`` is the global batch)."""
    from hoi_core.train import ddp as ddp_mod

    if steps < 1 or batch < 1:
        raise InputError("--steps and --batch must be positive")
    with ddp_mod.setup(ddp, device, batch, quiet) as ctx:
        r = _train_svho(ctx, dataset, ae_hand, ae_object, out, preset, steps, batch, lr, seed, split, resume,
                         ckpt_every, log_every, backbone, overrides, jitter, crop_jitter,
                         quiet or not ctx.is_main, init)
        if ctx.distributed:
            r["rank"] = ctx.rank        # the CLI prints on rank 0 only
        return r


def _train_svho(ctx, dataset, ae_hand, ae_object, out, preset, steps, batch, lr, seed, split, resume,
                ckpt_every, log_every, backbone, overrides, jitter, crop_jitter, quiet, init) -> dict:
    import torch

    from hoi_core.models.configs import svho_config
    from hoi_core.models.svho import SVHO

    run = common.prepare_run(out, resume, create=ctx.is_main)
    dev = ctx.device
    torch.manual_seed(seed)
    if resume:
        model, meta = SVHO.load(run / common.MODEL)
        info0 = meta.get("info", {})
    else:
        if ae_hand is None or ae_object is None:
            raise InputError("hoi train svho needs --ae-hand and --ae-object (trained P-VQ-VAE checkpoints)")
        aeh, mh = load_ae_for_svho(ae_hand)
        aeo, mo = load_ae_for_svho(ae_object)
        for p, m, want in ((ae_hand, mh, "hand"), (ae_object, mo, "object")):
            got = m.get("info", {}).get("part")
            if got not in (None, want):
                raise InputError(f"--ae-{want} {p}: is an autoencoder of the {got!r} part")
        if aeh.cfg.res != aeo.cfg.res:
            raise InputError(f"--ae-hand is {aeh.cfg.res}³, --ae-object {aeo.cfg.res}³: train both at one resolution")
        info0 = {}
        if init:
            if overrides or backbone:
                raise InputError("--init takes the config and backbone from its checkpoint; drop --set/--backbone")
            model, _ = SVHO.load(init)
            for name, ae in (("hand", aeh), ("object", aeo)):
                old = getattr(model, f"ae_{name}").cfg
                if (old.res, old.K, old.patch) != (ae.cfg.res, ae.cfg.K, ae.cfg.patch):
                    raise InputError(f"--init {init}: its {name} autoencoder is res {old.res}, K {old.K}, patch "
                                     f"{old.patch}; --ae-{name} is res {ae.cfg.res}, K {ae.cfg.K}, patch {ae.cfg.patch}")
            model = SVHO(model.cfg, aeh, aeo).load_heads_from(model)
            info0 = {"init": str(init)}
        else:
            model = SVHO(svho_config(preset, **(overrides or {})), aeh, aeo)
        if backbone:
            from hoi_core.models.resnet import load_torchvision_file
            load_torchvision_file(model.backbone, backbone)
    cfg = model.cfg
    res = model.ae_hand.cfg.res
    datasets = [dataset] if isinstance(dataset, (str, Path)) else list(dataset)
    frames = frames_with_sdf(datasets, res, split)
    t0 = time.perf_counter()
    z_h = encode_targets(model.ae_hand, frames, "hand")
    z_o = encode_targets(model.ae_object, frames, "object")
    t_targets = time.perf_counter() - t0
    wThs = [frame_wTh(f) for f in frames]
    samples = [(i, v) for i, f in enumerate(frames) for v in view_names(f)]
    if not samples:
        raise InputError(f"--dataset {', '.join(map(str, datasets))}: frames have no views")
    empty_frac = float(np.mean(np.concatenate([z_h.ravel(), z_o.ravel()]) == 0))
    if not quiet:
        print(f"{len(frames)} frames, {len(samples)} views; targets encoded in {t_targets:.1f} s; "
              f"{empty_frac:.0%} of latent cells are empty space (index 0)", flush=True)
    model.to(dev).train()
    opt = torch.optim.Adam(model.trainable_parameters(), lr=lr)
    rng, gen, step, order, pos = common.generators(run, resume, opt, seed, model)
    net = ctx.wrap(model, unused=True)        # backbone stages past the sampled feature layers get no gradient
    prog = common.Progress(run, steps, step, batch, log_every, quiet, reduce=ctx.mean if ctx.distributed else None,
                           write=ctx.is_main)
    info = {"dataset": [str(Path(d).resolve()) for d in datasets], "split": split, "n_frames": len(frames),
            "n_views": len(samples), "seed": seed, "lr": lr, "batch": batch, "device": str(dev),
            "empty_fraction": round(empty_frac, 4), "jitter": jitter, "crop_jitter": crop_jitter,
            "backbone_init": backbone or info0.get("backbone_init") or "scratch",
            **({"init": info0["init"]} if "init" in info0 else {})}
    t_start = time.perf_counter()

    def save(step_now: int, extra: dict):
        copy.deepcopy(model).to("cpu").save(run / common.MODEL, info={
            **info, "step": step_now, "train_s": round(time.perf_counter() - t_start, 1), **extra})
        common.save_train_state(run / common.STATE, step_now, opt, rng, gen,
                                {"order": [int(i) for i in order], "pos": pos}, model)

    while step < steps:
        idx, order, pos = common.draw(rng, order, pos, len(samples), batch)
        items = [samples[i] for i in idx]
        imgs, Ks, cThs, masks = [], [], [], []
        for fi, vname in items:
            margin, shift = 1.05, (0.0, 0.0)
            if crop_jitter > 0:
                # crop scale and position: the model must find the grid from the camera, not
                # from where the wrist crop happens to put it
                margin = 1.05 * (1.0 + rng.uniform(-0.5, 1.0) * crop_jitter)
                shift = tuple(rng.uniform(-crop_jitter, crop_jitter, 2))
            img, Kc, cTh, m = prepare_sample(frames[fi], vname, cfg.image_size, cfg.grid_center,
                                             cfg.grid_side, wThs[fi], margin=margin, shift=shift)
            if jitter > 0:
                a = 1.0 + rng.uniform(-jitter, jitter)
                b = rng.uniform(-jitter, jitter) * 0.5
                gain = 1.0 + rng.uniform(-jitter, jitter, (3, 1, 1)) * 0.5  # colour balance
                img = np.clip(img * a * gain + b, 0.0, 1.0)
            imgs.append(img)
            Ks.append(Kc)
            cThs.append(cTh)
            masks.append(m)
        sh = ctx.shard                              # this rank's block (all of the batch in one process)
        fidx = sh([fi for fi, _ in items])
        img_t = torch.from_numpy(sh(np.stack(imgs)).astype(np.float32)).to(dev)
        out = net(img_t, torch.from_numpy(sh(np.stack(Ks))).float().to(dev),
                  torch.from_numpy(sh(np.stack(cThs))).float().to(dev))
        targets = (out, torch.from_numpy(z_h[fidx]).to(dev), torch.from_numpy(z_o[fidx]).to(dev),
                   torch.from_numpy(sh(np.stack(masks))).to(dev))
        loss, logs = ddp_loss(ctx, model, *targets) if ctx.distributed else model.loss(*targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        prog.update(step, logs)
        if step % ckpt_every == 0 or step == steps:
            ctx.on_main(save, step, ctx.checkpoint_info(model))
    return {"run": str(run), "step": step, "checkpoint": str(run / common.MODEL)}


def ddp_loss(ctx, model, out: dict, z_hand, z_object, mask):
    """``SVHO.loss`` for one rank's block of a data-parallel batch: a class-weighted cross-entropy is
    Σ w·CE / Σ w, so each rank's is rescaled by its share of the whole batch's weight sum
    (:meth:`hoi_core.train.ddp.Context.share`) — DDP's average over ranks is then the whole batch's
    loss and gradient. The mask CE and the accuracies are plain means over equal blocks. The logged
    values, averaged over ranks, are those of the whole batch."""
    import torch
    import torch.nn.functional as F

    cfg = model.cfg
    w_h = model.class_weights(cfg.K_hand).to(z_hand.device)
    w_o = model.class_weights(cfg.K_object).to(z_hand.device)
    l_h = F.cross_entropy(out["hand"], z_hand, weight=w_h) * ctx.share(w_h[z_hand].sum())
    l_o = F.cross_entropy(out["object"], z_object, weight=w_o) * ctx.share(w_o[z_object].sum())
    total = l_h + l_o
    logs = {"ce_hand": float(l_h.detach()), "ce_object": float(l_o.detach())}
    if mask is not None and cfg.mask_weight > 0:
        l_m = F.cross_entropy(out["mask_logits"], mask)
        total = total + cfg.mask_weight * l_m
        logs["ce_mask"] = float(l_m.detach())
    with torch.no_grad():
        logs["acc_hand"] = float((out["hand"].argmax(1) == z_hand).float().mean())
        logs["acc_object"] = float((out["object"].argmax(1) == z_object).float().mean())
    return total, logs
