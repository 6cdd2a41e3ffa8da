"""Bench: iHOI inference — near-surface (coarse-to-fine) vs dense decoding of the SDF grid, same inputs.

For each frame of a rendered dataset (annotated hand, ``--views`` views), the fused SDF is decoded on
the 64³ hand grid densely (every voxel through the network: the naive way) and coarse to fine near the
surface (:func:`hoi_core.geometry.grid_torch.decode_near`, the default of ``hoi reconstruct --method
ihoi``). Printed: median seconds, network evaluations, the largest difference where the dense field is
within 0.3 truncations of the surface, and the sign agreement over the whole grid; plus the hand
refinement's time. Medians over ``--repeats``; the machine is shared, compare rows of one run.

    .venv/bin/python bench/ihoi.py data/estimate_test_categories_clean [--checkpoint CKPT] [--frames 3]
    .venv/bin/python bench/ihoi.py --train-configs      # seconds per training step of candidate configs

``--train-configs`` times one optimisation step (batch 8, 12 crops: the trainer's mean of 1.5 views per
sample) of the candidate CPU configurations on the same random inputs — how the ``cpu`` preset was
chosen (docs/ihoi.md).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--train-configs", action="store_true", help="time training steps of candidate configs")
    ap.add_argument("--checkpoint", default=None, help="iHOI checkpoint (default: the shipped one)")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--views", default="00", help="views to fuse (default 00: single-view iHOI)")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.train_configs:
        return train_configs(args.repeats)
    if not args.dataset:
        ap.error("give a dataset folder (or --train-configs)")

    from hoi_core.infer.ihoi import hand_from_annotations, predict_sdf, refine_hand
    from hoi_core.infer.image_only import load_image_views
    from hoi_core.models.ihoi import IHOI
    from hoi_core.models.weights import path as shipped
    from hoi_core.train.datasets import list_frames

    model, _ = IHOI.load(args.checkpoint or shipped("ihoi"))
    frames = list_frames(args.dataset, None)[: args.frames]
    rows = {"dense": [], "near": []}
    evals = {"dense": [], "near": []}
    diffs, signs, t_ref = [], [], []
    for fr in frames:
        views = load_image_views(fr, args.views)
        hand = hand_from_annotations(fr)
        out = {}
        for mode in ("dense", "near"):
            for _ in range(args.repeats):
                st = {}
                t0 = time.perf_counter()
                out[mode] = predict_sdf(model, views, hand, args.res, decode=mode, stats=st).tsdf
                rows[mode].append(time.perf_counter() - t0)
            evals[mode].append(st["points"])
        band = np.abs(out["dense"]) < 0.3 * model.cfg.trunc
        diffs.append(float(np.abs(out["near"] - out["dense"])[band].max()) if band.any() else 0.0)
        signs.append(float(np.mean(np.sign(out["near"]) == np.sign(out["dense"]))))
        t0 = time.perf_counter()
        refine_hand(out["near"], _grid(args.res), hand)
        t_ref.append(time.perf_counter() - t0)
    med = statistics.median
    print(f"iHOI decoding, {len(frames)} frames of {Path(args.dataset).name}, views {args.views}, {args.res}³, "
          f"{args.repeats} repeats; torch threads {__import__('torch').get_num_threads()}")
    print("| decoding | median s | network evaluations | max |near − dense| in band (m) | sign agreement |")
    print("|---|---:|---:|---:|---:|")
    print(f"| dense (every voxel) | {med(rows['dense']):.3f} | {int(med(evals['dense']))} | — | — |")
    print(f"| near-surface (ours, default) | {med(rows['near']):.3f} | {int(med(evals['near']))} | "
          f"{max(diffs):.2e} | {min(signs):.4f} |")
    print(f"speed-up {med(rows['dense']) / med(rows['near']):.1f}×; hand refinement (60 steps) median "
          f"{med(t_ref):.2f} s")
    return 0


CANDIDATES = [
    ("cpu (default)", {}),
    ("2048 points", {"n_points": 2048}),
    ("ResNet width 32", {"resnet_width": 32}),
    ("MLP 8 × 256, skip 4", {"hidden": 256, "layers": 8, "skip": 4}),
    ("paper (224², width 64, 8 × 512)", "paper"),
]


def train_configs(repeats: int) -> int:
    import torch

    from hoi_core.hand.embedding import hand_frame_output
    from hoi_core.hand.model import HandModel
    from hoi_core.models.configs import ihoi_config
    from hoi_core.models.ihoi import IHOI

    B, V = 8, 2
    print(f"iHOI training step, batch {B} (12 of {B * V} view slots used), Adam; torch threads {torch.get_num_threads()}")
    print("| config | parameters | median s/step |")
    print("|---|---:|---:|")
    for name, over in CANDIDATES:
        torch.manual_seed(0)
        cfg = ihoi_config(over) if isinstance(over, str) else ihoi_config("cpu", **over)
        m = IHOI(cfg).train()
        opt = torch.optim.Adam(m.parameters(), lr=1e-4)
        S, P = cfg.image_size, cfg.n_points
        img = torch.rand(B, V, 3, S, S)
        K = torch.tensor([[1.2 * S, 0, S / 2], [0, 1.2 * S, S / 2], [0, 0, 1.0]]).expand(B, V, 3, 3)
        cTh = torch.eye(4).repeat(B, V, 1, 1)
        cTh[..., 2, 3] = 0.7
        valid = torch.zeros(B, V, dtype=torch.bool)
        valid[:, 0] = True
        valid[: B // 2, 1] = True
        pts = torch.rand(B, P, 3) * 0.3 - 0.15
        gt = torch.rand(B, P) * 0.04 - 0.02
        hand = hand_frame_output(HandModel.builtin(), torch.zeros(B, 45))
        ts = []
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            loss, _ = m.loss(m(img, K, cTh, valid, pts, hand=hand), gt)
            opt.zero_grad()
            loss.backward()
            opt.step()
            ts.append(time.perf_counter() - t0)
        n = sum(p.numel() for p in m.parameters())
        print(f"| {name} | {n / 1e6:.2f} M | {statistics.median(ts[1:]):.3f} |")
    return 0


def _grid(res):
    from hoi_core.geometry.grid import hand_grid
    return hand_grid(res)


if __name__ == "__main__":
    raise SystemExit(main())
