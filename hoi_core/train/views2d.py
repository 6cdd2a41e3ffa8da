"""Trainers of the two 2D networks of the image-only reconstruction: ``hoi train segmenter`` and
``hoi train keypoints`` (docs/estimate.md).

Both read rendered datasets (exact targets: ``mask.png`` labels and ``annotations.json`` ``joints2d``),
hold every view of the chosen split in memory as uint8 tensors (a 160-frame × 8-view set at 256² is
~0.4 GB; no per-step PNG decoding — the gSDF#6 lesson), and use the common trainer plumbing
(:mod:`hoi_core.train.common`: resumable state in safetensors, log.jsonl, ``--device``).

Augmentation: colour (brightness, per-channel gain, contrast, noise) for both; the segmenter also gets
random zoom/shift and horizontal flips (labels do not depend on handedness); the keypoint crops get the
jitter of the pose-free crop (centre ± 12 % and side × 1.35–1.9 of the hand-mask box), never flips (a
flipped right hand is a left hand).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.errors import InputError
from hoi_core.train.common import MODEL, STATE, Progress, load_train_state, prepare_run, resolve_device, \
    save_train_state
from hoi_core.data.frames import read_json as _read_json, read_png as _read_png, list_frames, view_names


class ViewBank:
    """Every view of the given frames: rgb (N, H, W, 3) uint8, mask (N, H, W) uint8, joints2d (N, 21, 2),
    in_image (N, 21) bool, hand boxes from the mask (N, 4) = x0, y0, x1, y1 (NaN where no hand)."""

    def __init__(self, frames: list[Path], quiet: bool = True):
        rgb, mask, j2d, inimg, names = [], [], [], [], []
        size = None
        for fr in frames:
            ann = _read_json(fr / fmt.ANNOTATIONS_JSON, "annotations")
            av = ann.get("views")
            if not isinstance(av, list):
                raise InputError(f"{fr / fmt.ANNOTATIONS_JSON}: no 'views' list")
            for i, name in enumerate(view_names(fr)):
                vd = fr / "views" / name
                im = _read_png(vd / fmt.RGB_PNG, "RGB image", "RGB")
                m = _read_png(vd / fmt.MASK_PNG, "mask", "L")
                if size is None:
                    size = im.shape[:2]
                if im.shape[:2] != size or m.shape[:2] != size:
                    raise InputError(f"{vd}: image size {im.shape[:2]} differs from the first view's {size}; "
                                     "train on datasets rendered at one size")
                if i >= len(av) or "joints2d" not in av[i]:
                    raise InputError(f"{fr / fmt.ANNOTATIONS_JSON}: views[{i}] has no joints2d")
                rgb.append(im)
                mask.append(m)
                j2d.append(np.asarray(av[i]["joints2d"], np.float32))
                inimg.append(np.asarray(av[i].get("joints_in_image", [True] * 21), bool))
                names.append(f"{fr.name}/{name}")
        if not rgb:
            raise InputError("no views to train on")
        self.rgb = np.stack(rgb)
        self.mask = np.stack(mask)
        self.joints2d = np.stack(j2d)
        self.in_image = np.stack(inimg)
        self.names = names
        self.size = tuple(size)
        self.boxes, self.visible = hand_targets(self.mask, self.joints2d, self.in_image)

    def __len__(self):
        return len(self.rgb)


def hand_targets(mask: np.ndarray, joints2d: np.ndarray, in_image: np.ndarray):
    """(boxes (N, 4) = x0, y0, x1, y1 of the hand pixels, NaN where fewer than 30; visible (N, 21): the
    joint is in the image and its pixel is labelled hand, not hidden by the object or a distractor) of
    label maps (N, H, W) and joints (N, 21, 2) — the rendered banks' and the synthetic views'."""
    n, H, W = mask.shape
    boxes = np.full((n, 4), np.nan, np.float32)
    for k, m in enumerate(mask):
        ys, xs = np.nonzero(m == 1)
        if len(xs) >= 30:
            boxes[k] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    u = np.clip(np.floor(joints2d[..., 0]).astype(int), 0, W - 1)
    v = np.clip(np.floor(joints2d[..., 1]).astype(int), 0, H - 1)
    lab = mask[np.arange(n)[:, None], v, u]
    return boxes, in_image & (lab == 1)


def _frames(datasets, split):
    if isinstance(datasets, (str, Path)):
        datasets = [datasets]
    frames = [f for d in datasets for f in list_frames(d, split)]
    if not frames:
        raise InputError(f"--dataset {', '.join(map(str, datasets))}: no frames in split {split!r}")
    return frames


SEG_ROTATE_DEG = 25.0   # in-plane rotation of half the segmenter's training windows (uniform ±)
KP_ROTATE_DEG = 35.0    # in-plane rotation of 70 % of the keypoint crops (uniform ±)
KP_NEGATIVE_FRAC = 0.1  # keypoint crops moved off the hand (confidence target 0 for the joints left out)


def colour_jitter(x, gen, amount: float = 0.25):
    """x (B, 3, H, W) in [0, 1]: brightness, per-channel gain, contrast and noise."""
    import torch
    B = x.shape[0]
    if amount <= 0:
        return x
    r = lambda *s: torch.rand(*s, generator=gen, device=x.device)  # noqa: E731
    bright = 1 + amount * (2 * r(B, 1, 1, 1) - 1)
    chan = 1 + 0.4 * amount * (2 * r(B, 3, 1, 1) - 1)
    mean = x.mean((1, 2, 3), keepdim=True)
    contrast = 1 + amount * (2 * r(B, 1, 1, 1) - 1)
    x = (x - mean) * contrast + mean
    x = x * bright * chan
    x = x + 0.03 * amount * torch.randn(x.shape, generator=gen, device=x.device)
    return x.clamp(0, 1)


# ---------------------------------------------------------------------------------------------
# segmenter

def _seg_batch(bank: ViewBank, idx, S: int, gen, augment: bool, device, crop: int = 160):
    """Augmented training windows ``crop``² at the image's own pixel scale × a random zoom, centred
    near the hand 70 % of the time; without ``augment`` the whole image resized to S²."""
    import torch
    import torch.nn.functional as F
    x = torch.from_numpy(bank.rgb[idx]).to(device).permute(0, 3, 1, 2).float() / 255.0
    m = torch.from_numpy(bank.mask[idx].astype(np.int64)).to(device)
    B = len(idx)
    H, W = bank.size
    if augment:
        r = lambda *s: torch.rand(*s, generator=gen, device=device)  # noqa: E731
        z = torch.exp((r(B) * 2 - 1) * np.log(1.3)) * (S / max(H, W))   # zoom (S: the inference scale)
        flip = r(B) < 0.5
        b = torch.from_numpy(np.nan_to_num(bank.boxes[idx], nan=-1.0)).to(device)
        hc = torch.stack([(b[:, 0] + b[:, 2]) / W - 1, (b[:, 1] + b[:, 3]) / H - 1], -1)
        has = (b[:, 0] >= 0) & (r(B) < 0.7)
        c = torch.where(has[:, None], hc + (r(B, 2) * 2 - 1) * 0.25, (r(B, 2) * 2 - 1) * 0.6)
        theta = torch.zeros(B, 2, 3, device=device)
        # in-plane rotation of the window (isotropic in pixels: rotate in crop units, then scale)
        ang = (r(B) * 2 - 1) * np.radians(SEG_ROTATE_DEG) * (r(B) < 0.5)
        ca, sa = torch.cos(ang), torch.sin(ang)
        sx = torch.where(flip, -1.0, 1.0) * (crop / W) / z
        sy = (crop / H) / z
        theta[:, 0, 0], theta[:, 0, 1] = sx * ca, -sx * sa
        theta[:, 1, 0], theta[:, 1, 1] = sy * sa, sy * ca
        theta[:, :, 2] = c
        grid = F.affine_grid(theta, (B, 3, crop, crop), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        m = F.grid_sample(m[:, None].float(), grid, mode="nearest", padding_mode="zeros",
                          align_corners=False)[:, 0].round().long()
        x = colour_jitter(x, gen)
    elif x.shape[-2:] != (S, S):
        x = F.interpolate(x, size=(S, S), mode="bilinear", align_corners=False, antialias=True)
        m = F.interpolate(m[:, None].float(), size=(S, S), mode="nearest")[:, 0].long()
    return x, m


BG_OR_TABLE = 5   # a segmenter target of the synthetic views: background or table (they have no table)


def seg_loss(logits, target, weights):
    """Class-weighted cross-entropy + soft Dice on hand/object/distractor. A target pixel of
    :data:`BG_OR_TABLE` scores the summed probability of background and table (synthetic views
    composite a picture that may be either)."""
    import torch
    import torch.nn.functional as F
    either = target == BG_OR_TABLE
    if not bool(either.any()):
        ce = F.cross_entropy(logits, target, weight=weights)
    else:
        logp = logits.log_softmax(1)
        t = torch.where(either, 0, target)
        nll = -logp.gather(1, t[:, None])[:, 0]
        nll = torch.where(either, -torch.logsumexp(logp[:, [0, 4]], 1), nll)
        w = weights[t]
        ce = (nll * w).sum() / w.sum()
    p = logits.softmax(1)
    dice = 0.0
    for c in (1, 2, 3):
        t = (target == c).float()
        inter = (p[:, c] * t).sum((1, 2))
        den = p[:, c].sum((1, 2)) + t.sum((1, 2))
        dice = dice + (1 - (2 * inter + 1) / (den + 1)).mean()
    return ce + 0.5 * dice / 3, float(ce.detach()), float(dice.detach()) / 3


def iou_per_class(pred: np.ndarray, target: np.ndarray, n_classes: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(intersection, union) counts per class of two label maps (for IoU summed over images)."""
    inter = np.array([np.sum((pred == c) & (target == c)) for c in range(n_classes)], np.int64)
    union = np.array([np.sum((pred == c) | (target == c)) for c in range(n_classes)], np.int64)
    return inter, union


def _check_synthetic_frac(synthetic_frac) -> None:
    if not (np.isfinite(synthetic_frac) and 0.0 <= synthetic_frac <= 1.0):
        raise InputError(f"--synthetic-frac {synthetic_frac}: must be in [0, 1]")


def train_segmenter(datasets, out, preset="cpu", steps=3000, batch=8, lr=2e-3, seed=0, split="train",
                    resume=False, ckpt_every=200, log_every=20, device="auto", overrides=None, quiet=False,
                    crop=160, stop_after: int | None = None, init=None, synthetic=None,
                    synthetic_frac: float = 0.5) -> dict:
    """Train the segmenter on rendered ``datasets`` and, with ``synthetic`` (as :func:`train_keypoints`),
    on ray-cast synthetic views too (``round(batch × synthetic_frac)`` windows a batch; their
    background pixels are :data:`BG_OR_TABLE`)."""
    import torch
    from hoi_core.models.configs import segmenter_config
    from hoi_core.models.segmenter import Segmenter

    _check_schedule(steps, batch, lr)
    _check_synthetic_frac(synthetic_frac)
    run = prepare_run(out, resume)
    dev = resolve_device(device)
    t0 = time.perf_counter()
    bank = ViewBank(_frames(datasets, split))
    syn = _synthetic_source(synthetic, seed)
    n_syn = int(round(batch * synthetic_frac)) if syn is not None else 0
    t_load = time.perf_counter() - t0
    cfg = segmenter_config(preset, **(overrides or {}))
    torch.manual_seed(seed)
    model = Segmenter(cfg).to(dev)
    if init:
        _load_init(model, Segmenter.load(init)[0], init)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device=dev).manual_seed(seed)
    start = 0
    if resume:
        meta = load_train_state(run / STATE, opt, rng, gen, model=model)
        start = int(meta["step"])
    freq = np.bincount(bank.mask.reshape(-1), minlength=5).astype(np.float64) + 1
    weights = torch.tensor((freq.sum() / freq) ** 0.5, dtype=torch.float32)
    weights = (weights / weights.mean()).clamp(0.2, 5.0).to(dev)
    sched = _cosine(opt, lr, steps)
    prog = Progress(run, steps, start, batch, log_every, quiet)
    info = {"datasets": [str(d) for d in (datasets if isinstance(datasets, (list, tuple)) else [datasets])],
            "split": split, "views": len(bank), "seed": seed, "preset": preset, "load_s": round(t_load, 1),
            "train_crop": crop, "init": str(init) if init else None,
            "synthetic": None if syn is None else {"views": len(syn), "per_batch": n_syn,
                                                   "source": _source_name(synthetic)}}
    if crop < 32 or crop % 16:
        raise InputError(f"--crop {crop}: must be a multiple of 16, at least 32")
    if syn is not None and syn.size != bank.size:
        raise InputError(f"synthetic views are {syn.size[0]}x{syn.size[1]}, the datasets' views "
                         f"{bank.size[0]}x{bank.size[1]}: make them at the datasets' size")
    model.train()
    for step in range(start + 1, steps + 1):
        sched(step)
        x, m = _seg_batch(bank, rng.integers(0, len(bank), batch - n_syn), cfg.image_size, gen, True, dev, crop)
        if n_syn:
            xs, ms = _seg_batch(syn, rng.integers(0, len(syn), n_syn), cfg.image_size, gen, True, dev, crop)
            x, m = torch.cat([x, xs]), torch.cat([m, torch.where(ms == 0, BG_OR_TABLE, ms)])
        loss, ce, dice = seg_loss(model(x), m, weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        prog.update(step, {"loss": float(loss.detach()), "ce": ce, "dice": dice})
        stop = stop_after is not None and step - start >= stop_after
        if step % ckpt_every == 0 or step == steps or stop:
            info["step"] = step
            model.save(run / MODEL, info)
            save_train_state(run / STATE, step, opt, rng, gen, {"kind": "segmenter"}, model=model)
        if stop:
            return {"checkpoint": str(run / MODEL), "step": step, "info": info}
    info["train_s"] = round(time.perf_counter() - t0, 1)
    model.save(run / MODEL, info)
    return {"checkpoint": str(run / MODEL), "step": steps, "info": info}


# ---------------------------------------------------------------------------------------------
# keypoints

def _rotate_crops(crops, uv, gen):
    """Rotate square crops (B, C, S, S) about their centres by a random angle (±KP_ROTATE_DEG, on 70 %
    of the batch) and their keypoints ``uv`` (B, J, 2) crop pixels with them."""
    import torch
    import torch.nn.functional as F
    B, C, S, _ = crops.shape
    r = torch.rand(B, 2, generator=gen, device="cpu")
    ang = ((r[:, 0] * 2 - 1) * np.radians(KP_ROTATE_DEG) * (r[:, 1] < 0.7)).to(torch.float64)
    ca, sa = torch.cos(ang), torch.sin(ang)
    A = torch.stack([torch.stack([ca, -sa], -1), torch.stack([sa, ca], -1)], -2)   # (B, 2, 2)
    theta = torch.zeros(B, 2, 3, dtype=torch.float64)
    theta[:, :, :2] = A
    grid = F.affine_grid(theta.to(crops), (B, C, S, S), align_corners=False)
    out = F.grid_sample(crops, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    # output n_out samples input A · n_out, so a point at input n appears at Aᵀ n (normalised coords)
    n = torch.from_numpy(uv).to(torch.float64) * (2.0 / S) - 1.0
    n_out = torch.einsum("bij,bki->bkj", A, n)
    return out, ((n_out + 1.0) * (S / 2.0)).numpy()


def _kp_batch(bank: ViewBank, idx, cfg, gen, augment: bool, device):
    """Crops around jittered hand-mask boxes, targets in crop pixels, visibility and in-crop flags."""
    import torch
    from hoi_core.models.keypoints import crop_images, to_crop
    b = bank.boxes[idx].astype(np.float64)
    cx, cy = 0.5 * (b[:, 0] + b[:, 2]), 0.5 * (b[:, 1] + b[:, 3])
    side = np.maximum(np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]), 1.0)
    B = len(idx)
    if augment:
        r = torch.rand(B, 6, generator=gen, device="cpu").numpy().astype(np.float64)
        side = side * (1.35 + 0.55 * r[:, 0])
        cx = cx + (r[:, 1] * 2 - 1) * 0.12 * side
        cy = cy + (r[:, 2] * 2 - 1) * 0.12 * side
        # negatives: a crop of the same size elsewhere (a distractor, the table), 1–3 sides away, so the
        # confidence learns "no hand here" (it picks the hand among the segmenter's candidate blobs)
        neg = r[:, 3] < KP_NEGATIVE_FRAC
        ang = r[:, 4] * 2 * np.pi
        dist = side * (1.0 + 2.0 * r[:, 5])
        cx = np.where(neg, cx + np.cos(ang) * dist, cx)
        cy = np.where(neg, cy + np.sin(ang) * dist, cy)
    else:
        side = side * cfg.box_scale
    side = np.maximum(side, cfg.min_box_px)
    boxes = np.stack([cx, cy, side], -1)
    x = torch.from_numpy(bank.rgb[idx]).to(device).permute(0, 3, 1, 2).float() / 255.0
    S = cfg.crop_size
    crops = crop_images(x, torch.from_numpy(boxes).float().to(device), S)
    uv = to_crop(bank.joints2d[idx].astype(np.float64), boxes, S)
    if augment:
        crops, uv = _rotate_crops(crops, uv, gen)
        crops = colour_jitter(crops, gen)
    in_crop = (uv >= 0).all(-1) & (uv < S).all(-1) & bank.in_image[idx]
    vis = bank.visible[idx] & in_crop
    return crops, torch.from_numpy(uv).float().to(device), torch.from_numpy(in_crop).to(device), \
        torch.from_numpy(vis).to(device), boxes


def kp_loss(out, uv, in_crop, vis, cfg, hm_weight: float = 0.5):
    import torch
    import torch.nn.functional as F
    S = cfg.crop_size
    w = torch.where(vis, 1.0, 0.3) * in_crop.float()
    l1 = ((out["uv"] - uv).abs().sum(-1) / S * w).sum() / w.sum().clamp_min(1)
    hm = out["heatmap"]
    B, J, h, ww = hm.shape
    cx = (torch.arange(ww, device=hm.device) + 0.5) * (S / ww)
    cy = (torch.arange(h, device=hm.device) + 0.5) * (S / h)
    sig = cfg.heatmap_sigma * S / ww
    gx = torch.exp(-0.5 * ((cx[None, None] - uv[..., 0:1]) / sig) ** 2)   # (B, J, w)
    gy = torch.exp(-0.5 * ((cy[None, None] - uv[..., 1:2]) / sig) ** 2)
    tgt = gy[..., :, None] * gx[..., None, :]
    tgt = tgt / tgt.sum((-1, -2), keepdim=True).clamp_min(1e-8)
    ce = -(tgt * hm.clamp_min(1e-8).log()).sum((-1, -2))
    l_hm = (ce * w).sum() / w.sum().clamp_min(1)
    l_conf = F.binary_cross_entropy_with_logits(out["conf_logit"], vis.float())
    return l1 * 10 + hm_weight * l_hm + 0.5 * l_conf, {"l1_px": float(l1.detach()) * S, "hm": float(l_hm.detach()),
                                                 "conf": float(l_conf.detach())}


def _usable(bank) -> np.ndarray:
    """Indices of the views that show the hand (≥ 30 hand pixels and ≥ 10 joints in the image)."""
    return np.nonzero(np.isfinite(bank.boxes[:, 0]) & (bank.in_image.sum(1) >= 10))[0]


def _synthetic_source(synthetic, seed: int):
    """``synthetic``: None, a count (generated now, seeded by the run's seed), bank path(s) written by
    :func:`hoi_core.train.synth_views.save_bank`, or a bank."""
    from hoi_core.train import synth_views
    if synthetic is None:
        return None
    if isinstance(synthetic, (synth_views.SynthBank, ViewBank)):
        return synthetic
    if isinstance(synthetic, int) and not isinstance(synthetic, bool):
        return synth_views.synth_bank(synthetic, seed=seed + 7919)
    return synth_views.load_bank(synthetic)


def _source_name(synthetic):
    if isinstance(synthetic, (int, str)):
        return synthetic
    if isinstance(synthetic, (list, tuple)):
        return [str(p) for p in synthetic]
    return "bank"


def train_keypoints(datasets, out, preset="cpu", steps=3000, batch=16, lr=2e-3, seed=0, split="train",
                    resume=False, ckpt_every=200, log_every=20, device="auto", overrides=None,
                    quiet=False, stop_after: int | None = None, init=None, synthetic=None,
                    synthetic_frac: float = 0.5) -> dict:
    """Train the keypoint network on rendered ``datasets`` and, with ``synthetic`` (a view count or
    saved banks, :mod:`hoi_core.train.synth_views`), on ray-cast synthetic views too: each batch then
    takes ``round(batch × synthetic_frac)`` crops from the synthetic views (all of them when no
    dataset is given)."""
    import torch
    from hoi_core.models.configs import keypoint_config
    from hoi_core.models.keypoints import KeypointNet

    _check_schedule(steps, batch, lr)
    _check_synthetic_frac(synthetic_frac)
    if not datasets and synthetic is None:
        raise InputError("give --dataset, --synthetic, or both")
    run = prepare_run(out, resume)
    dev = resolve_device(device)
    t0 = time.perf_counter()
    bank = ViewBank(_frames(datasets, split)) if datasets else None
    syn = _synthetic_source(synthetic, seed)
    ok = _usable(bank) if bank is not None else np.zeros(0, int)
    ok_syn = _usable(syn) if syn is not None else np.zeros(0, int)
    if bank is not None and not len(ok):
        raise InputError("no view shows the hand (≥ 30 hand pixels and ≥ 10 joints in the image)")
    if syn is not None and not len(ok_syn):
        raise InputError("no synthetic view shows the hand")
    n_syn = batch if bank is None else (int(round(batch * synthetic_frac)) if syn is not None else 0)
    t_load = time.perf_counter() - t0
    cfg = keypoint_config(preset, **(overrides or {}))
    torch.manual_seed(seed)
    model = KeypointNet(cfg).to(dev)
    if init:
        _load_init(model, KeypointNet.load(init)[0], init)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device=dev).manual_seed(seed)
    start = 0
    if resume:
        meta = load_train_state(run / STATE, opt, rng, gen, model=model)
        start = int(meta["step"])
    sched = _cosine(opt, lr, steps)
    prog = Progress(run, steps, start, batch, log_every, quiet)
    dsets = [] if not datasets else (datasets if isinstance(datasets, (list, tuple)) else [datasets])
    info = {"datasets": [str(d) for d in dsets],
            "split": split, "views": int(len(ok)), "seed": seed, "preset": preset, "load_s": round(t_load, 1),
            "init": str(init) if init else None,
            "synthetic": None if syn is None else {"views": int(len(ok_syn)), "per_batch": n_syn,
                                                   "source": _source_name(synthetic)}}
    model.train()
    for step in range(start + 1, steps + 1):
        sched(step)
        parts = []
        if batch - n_syn > 0:
            parts.append(_kp_batch(bank, ok[rng.integers(0, len(ok), batch - n_syn)], cfg, gen, True, dev))
        if n_syn > 0:
            parts.append(_kp_batch(syn, ok_syn[rng.integers(0, len(ok_syn), n_syn)], cfg, gen, True, dev))
        crops, uv, in_crop, vis = (torch.cat([p[k] for p in parts]) for k in range(4))
        loss, logs = kp_loss(model(crops), uv, in_crop, vis, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        prog.update(step, {"loss": float(loss.detach()), **logs})
        stop = stop_after is not None and step - start >= stop_after
        if step % ckpt_every == 0 or step == steps or stop:
            info["step"] = step
            model.save(run / MODEL, info)
            save_train_state(run / STATE, step, opt, rng, gen, {"kind": "keypoints"}, model=model)
        if stop:
            return {"checkpoint": str(run / MODEL), "step": step, "info": info}
    info["train_s"] = round(time.perf_counter() - t0, 1)
    model.save(run / MODEL, info)
    return {"checkpoint": str(run / MODEL), "step": steps, "info": info}


# ---------------------------------------------------------------------------------------------
# evaluation: hoi eval views2d

def eval_views2d(datasets, segmenter, keypoints, out=None, split="test", max_frames=None, quiet=False) -> dict:
    """Mask IoU per class (summed over views) and 2D keypoint error (pixels, visible joints) with the
    pose-free crop (hand box from the predicted mask; no annotation read to predict)."""
    from hoi_core.models.keypoints import KeypointNet, hand_boxes
    from hoi_core.models.segmenter import CLASS_NAMES, Segmenter

    seg, _ = Segmenter.load(segmenter) if isinstance(segmenter, (str, Path)) else (segmenter, None)
    kp, _ = KeypointNet.load(keypoints) if isinstance(keypoints, (str, Path)) else (keypoints, None)
    frames = _frames(datasets, split)
    if max_frames is not None:
        frames = frames[:max_frames]
    bank = ViewBank(frames)
    inter = np.zeros(5, np.int64)
    union = np.zeros(5, np.int64)
    errs, errs_all, found, n_hand = [], [], 0, 0
    probs = seg.predict(list(bank.rgb))
    for k, p in enumerate(probs):
        pred = p.argmax(-1)
        i, u = iou_per_class(pred, bank.mask[k])
        inter += i
        union += u
        if not np.isfinite(bank.boxes[k, 0]):
            continue
        n_hand += 1
        cands = hand_boxes(p[..., 1], kp.cfg.box_scale, kp.cfg.min_box_px)
        if not cands:
            continue
        found += 1
        uv, conf, _ = kp.predict_located([bank.rgb[k]], [cands])
        uv, conf = uv[0], conf[0]
        e = np.linalg.norm(uv - bank.joints2d[k], axis=-1)
        errs.extend(e[bank.visible[k]].tolist())
        errs_all.extend(e[bank.in_image[k]].tolist())
    iou = {CLASS_NAMES[c]: float(inter[c] / union[c]) if union[c] else float("nan") for c in range(5)}
    e = np.asarray(errs)
    ea = np.asarray(errs_all)
    res = {"views": len(bank), "frames": len(frames), "split": split, "iou": iou,
           "hand_found": f"{found}/{n_hand}",
           "kp_visible_px": {"median": float(np.median(e)) if len(e) else None,
                             "mean": float(e.mean()) if len(e) else None,
                             "pck@5px": float((e < 5).mean()) if len(e) else None, "n": int(len(e))},
           "kp_all_in_image_px": {"median": float(np.median(ea)) if len(ea) else None,
                                  "mean": float(ea.mean()) if len(ea) else None, "n": int(len(ea))}}
    if out is not None:
        from hoi_core.atomic import write_text as atomic_write_text
        atomic_write_text(Path(out) / "views2d.json", json.dumps(res, indent=1))
    if not quiet:
        print(json.dumps(res, indent=1))
    return res


# ---------------------------------------------------------------------------------------------

def _load_init(model, other, path) -> None:
    """Fine-tuning: copy ``other``'s weights (a checkpoint of the same kind; the networks are fully
    convolutional, so the input size of --config/--set may differ, the widths may not)."""
    try:
        model.load_state_dict(other.state_dict(), strict=True)
    except RuntimeError as e:
        raise InputError(f"--init {path}: its weights do not fit this config ({str(e).splitlines()[0]}); "
                         "keep the checkpoint's widths") from None


def _check_schedule(steps, batch, lr):
    if not (isinstance(steps, int) and steps >= 1):
        raise InputError(f"--steps {steps}: must be a positive integer")
    if not (isinstance(batch, int) and batch >= 1):
        raise InputError(f"--batch {batch}: must be a positive integer")
    if not (np.isfinite(lr) and lr > 0):
        raise InputError(f"--lr {lr}: must be a positive finite number")


def _cosine(opt, lr, steps, warmup=100):
    import math

    def set_lr(step):
        w = min(1.0, step / max(1, warmup))
        f = 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps))
        for g in opt.param_groups:
            g["lr"] = lr * w * (0.05 + 0.95 * f)
    return set_lr
