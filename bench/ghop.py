"""The G-HOP prior on held-out grasps (docs/ghop.md): representation, denoiser and sampling, side by side.

1. **Object channels**: the autoencoder's round trip (64³ TSDF → 16³×4 latent → 64³) on a held-out grasp bank
   (new objects, ``hoi dataset grasp-bank --seed 1``) against the naive compression to the same number of
   numbers (trilinear resampling to 25³ ≈ 16³×4 values and back): IoU of the inside cells, L1 in the band
   (|TSDF| < trunc, mm), sign agreement.
2. **Hand channels**: the skeletal field of each held-out grasp, fitted back (joint error, mm).
3. **Denoiser**: the held-out loss at fixed timesteps and noises, conditional vs. unconditional (a category
   condition that helps lowers it).
4. **Sampling**: ``--n`` samples per category (DDIM 50 steps, guidance 2): seconds per sample (DDIM alone and
   with the hand fit), diversity (hand-vertex std, cm; thesis Fig. 7.12), contact ratio and mean penetration of
   the fitted hand into the decoded object; the same figures for the held-out bank's real grasps as reference.

    .venv/bin/python bench/ghop.py --bank data/ghop_bank_test [--checkpoint CKPT] [--n 8] [--categories mug,bottle]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def iou_l1(pred, ref, trunc):
    pi, ri = pred < 0, ref < 0
    iou = float((pi & ri).sum() / max((pi | ri).sum(), 1))
    band = np.abs(ref) < trunc * 0.999
    return iou, float(np.abs(pred - ref)[band].mean() * 1000), float((pi == ri).mean())


def main(argv=None) -> int:
    import torch
    import torch.nn.functional as F

    from hoi_core.hand.skeletal import field_joints
    from hoi_core.objects import CATEGORIES
    from hoi_core.prior.sample import hand_vertex_std_cm, load_prior, sample, to_result
    from hoi_core.train.grasp_bank import load_samples

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bank", required=True, help="held-out grasp bank")
    ap.add_argument("--checkpoint", help="G-HOP checkpoint (default: the shipped one)")
    ap.add_argument("--n", type=int, default=8, help="samples per category")
    ap.add_argument("--categories", default="mug,bottle,bowl,knife,ball,box")
    ap.add_argument("--limit", type=int, default=64, help="held-out grasps for parts 1-3")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    model, meta = load_prior(args.checkpoint)
    cfg = model.cfg
    data = load_samples([args.bank], limit=args.limit)
    print(f"checkpoint step {meta['info'].get('step')}, trained on {meta['info'].get('n_samples')} grasps; "
          f"held-out: {len(data)} grasps of {len(set(data.object_index.tolist()))} new objects ({args.bank})")

    # 1. object channels
    rows = {"autoencoder (16³×4)": [], "resample 25³ (same size)": []}
    for i in range(len(data)):
        ref = data.object_tsdf[i].astype(np.float32)
        with torch.no_grad():
            z = model.encode_object(torch.from_numpy(ref)[None])
            rec = model.decode_object(z)[0].numpy()
            lo = F.interpolate(torch.from_numpy(ref)[None, None], size=(25, 25, 25), mode="trilinear", align_corners=False)
            naive = F.interpolate(lo, size=ref.shape, mode="trilinear", align_corners=False)[0, 0].numpy()
        rows["autoencoder (16³×4)"].append(iou_l1(rec, ref, cfg.trunc))
        rows["resample 25³ (same size)"].append(iou_l1(naive, ref, cfg.trunc))
    print("\n1. object channels, held-out TSDFs (64³, 5 mm cells)")
    print(f"{'method':<28}{'IoU':>7}{'L1 band mm':>12}{'sign':>8}")
    for k, v in rows.items():
        a = np.asarray(v)
        print(f"{k:<28}{a[:, 0].mean():>7.3f}{a[:, 1].mean():>12.2f}{a[:, 2].mean():>8.4f}")

    # 2. hand channels
    hm = model.hand_model()
    k = min(len(data), 16)
    pose = torch.from_numpy(data.hand_pose[:k]).float()
    betas = torch.from_numpy(data.betas[:k]).float()
    h = model.hand_field(pose, betas)
    x = torch.cat([torch.zeros(k, cfg.z_channels, *h.shape[2:]), h], 1)
    t0 = time.perf_counter()
    dec = model.decode(x, fit_hand=True)
    t_fit = (time.perf_counter() - t0) / k
    ref = field_joints(hm, hm.keypoints(pose, betas), "keypoints21").double()
    err = (dec["joints"] - ref).norm(dim=-1) * 1000
    print(f"\n2. hand channels: field → fit on {k} held-out grasps: joint error mean {float(err.mean()):.2f} mm, "
          f"max {float(err.max()):.2f} mm; {t_fit:.2f} s per hand")

    # 3. denoiser
    from hoi_core.train.ghop import batch_grids
    rng = np.random.default_rng(0)
    x0, cat = batch_grids(model, data, list(range(len(data))), rng, 0.0, 0.0)
    out = {}
    with torch.no_grad():
        for name, c in (("conditional", cat), ("unconditional", torch.full_like(cat, model.null_category))):
            losses = []
            for frac in (0.1, 0.3, 0.5, 0.7, 0.9):
                g = torch.Generator().manual_seed(int(frac * 100))
                tt = torch.full((len(x0),), int(frac * (cfg.timesteps - 1)), dtype=torch.long)
                noise = torch.randn(x0.shape, generator=g)
                x_t = model.diffusion.q_sample(x0, tt, noise)
                x0h = model.clamp_x0(model.predict(x_t, tt, c, 1.0)[0])
                losses.append(float(((x0h - x0) ** 2).mean()))
            out[name] = losses
    print("\n3. denoiser: held-out x₀ MSE at t/T = 0.1, 0.3, 0.5, 0.7, 0.9 (fixed noises)")
    for name, v in out.items():
        print(f"{name:<16}" + "".join(f"{x:>8.4f}" for x in v) + f"   mean {np.mean(v):.4f}")

    # 4. sampling
    print(f"\n4. sampling, {args.n} per category (DDIM 50, guidance 2, hand fit 300 steps)")
    print(f"{'category':<16}{'s/sample':>9}{'DDIM s':>8}{'div cm':>8}{'contact':>8}{'pen mm':>8}{'empty':>6}"
          f"{'| held-out div cm':>18}{'grasps':>7}")
    full = load_samples([args.bank])
    for c in [c for c in args.categories.split(",") if c]:
        if c not in CATEGORIES:
            raise SystemExit(f"--categories: unknown {c}")
        ss = sample(model, c, args.n, seed=0)
        recs, verts = [], []
        for j, s in enumerate(ss):
            _, rec, hv = to_result(model, s, c, j, {})
            recs.append(rec)
            verts.append(hv)
        ok = [r for r in recs if not r["object_empty"]]
        print(f"{c:<16}{np.mean([s['seconds']['total'] for s in ss]):>9.2f}"
              f"{np.mean([s['seconds']['diffusion'] for s in ss]):>8.2f}{hand_vertex_std_cm(np.stack(verts)):>8.2f}"
              f"{np.mean([bool(r['contact']) for r in ok]) if ok else 0:>8.2f}"
              f"{np.mean([r['max_penetration_mm'] for r in ok]) if ok else float('nan'):>8.1f}"
              f"{len(recs) - len(ok):>6}{_real_div(hm, full, CATEGORIES.index(c)):>18}"
              f"{int((full.category == CATEGORIES.index(c)).sum()):>7}")
    return 0


def _real_div(hm, data, ci: int) -> str:
    """Diversity of the held-out bank's own grasps of one category (hand frame), the reference."""
    import torch

    from hoi_core.prior.sample import hand_vertex_std_cm

    sel = data.category == ci
    if sel.sum() < 2:
        return "-"
    with torch.no_grad():
        hv = hm(hand_pose=torch.from_numpy(data.hand_pose[sel]).float(),
                betas=torch.from_numpy(data.betas[sel]).float()).vertices
    return f"{hand_vertex_std_cm(hv.double().numpy()):.2f}"


if __name__ == "__main__":
    sys.exit(main())
