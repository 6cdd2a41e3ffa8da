"""``hoi train segmenter``, ``hoi train keypoints`` and ``hoi eval views2d``: the 2D networks of the
image-only reconstruction (docs/estimate.md)."""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_int

import json
from pathlib import Path

import numpy as np


def register(sub):
    from hoi_core.cli.main import group
    from hoi_core.cli.train import _common_no_dataset

    g = group(sub, "train", "train the models (P-VQ-VAE autoencoders, SVHO classifier)")
    for name, fn, batch, what in (("segmenter", cmd_segmenter, 8, "the 5-class full-image segmenter"),
                                  ("keypoints", cmd_keypoints, 16, "the 21-keypoint hand detector")):
        p = g.add_parser(name, help=f"train {what} (image-only reconstruction)",
                         description=f"Train {what} on rendered datasets (exact mask / joints2d targets).")
        p.add_argument("--dataset", required=name == "segmenter", action="append",
                       help="rendered dataset folder (repeatable)")
        _common_no_dataset(p, 3000, batch=batch, lr=2e-3)
        if name == "segmenter":
            p.add_argument("--crop", type=positive_int, default=160, help="training window side in pixels (default 160)")
        p.add_argument("--synthetic", metavar="N|BANK.npz", action="append", default=None,
                       help="also train on ray-cast synthetic views: a count generated now (seeded by "
                            "--seed), or banks saved by `hoi dataset synth-views` (repeatable)")
        p.add_argument("--synthetic-frac", type=float, default=0.5,
                       help="share of each batch taken from the synthetic views (default 0.5)")
        p.add_argument("--init", metavar="CKPT", help=f"fine-tune: start from this {name} checkpoint's weights "
                                                      "(same widths; --config/--set may change the input size)")
        p.set_defaults(func=fn)
    gd = group(sub, "dataset", "inspect and post-process rendered datasets")
    p = gd.add_parser("synth-views", help="ray-cast synthetic hand views for the 2D networks (no rendering)",
                      description="Write N synthetic views (random grasp-like hand poses, held objects, "
                                  "distractors, lights and pictures; exact joints2d and masks) to one .npz bank "
                                  "for `hoi train keypoints|segmenter --synthetic BANK.npz`; see "
                                  "hoi_core/train/synth_views.py.")
    p.add_argument("--n", type=positive_int, required=True, help="number of views")
    p.add_argument("--out", required=True, help="bank file to write (.npz)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=positive_int, default=256, help="square image side in px (default 256, "
                                                                  "the training renders')")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--categories", default="", help="comma-separated object categories (default: ObMan)")
    p.add_argument("--no-progress", action="store_true")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=cmd_synth_views)

    ge = group(sub, "eval", "evaluate reconstructions and models")
    p = ge.add_parser("views2d", help="mask IoU per class and 2D keypoint error of the 2D networks",
                      description="Per-class mask IoU and 2D keypoint error (pixels, visible joints) with the "
                                  "pose-free crop, on a rendered dataset split.")
    p.add_argument("--dataset", required=True, action="append")
    p.add_argument("--segmenter", default=None, help="segmenter checkpoint (default: the shipped one)")
    p.add_argument("--keypoints", default=None, help="keypoint checkpoint (default: the shipped one)")
    p.add_argument("--split", default="test")
    p.add_argument("--max-frames", type=positive_int, default=None)
    p.add_argument("--out", default=None, help="folder for views2d.json")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=cmd_eval_views2d)


def _run_args(args):
    from hoi_core.cli.train import _overrides, _threads, check_common
    check_common(args)
    _threads(args.threads)
    return dict(preset=args.config, steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed,
                split=None if args.split == "all" else args.split, resume=args.resume,
                ckpt_every=args.ckpt_every, log_every=args.log_every, device=args.device,
                overrides=_overrides(args.set), quiet=args.quiet, init=args.init)


def _synthetic_arg(args):
    """--synthetic: None, one count, or bank files."""
    syn = args.synthetic
    if syn is None:
        return None
    counts = [x for x in syn if x.strip().lstrip("+-").isdigit()]
    if counts and len(syn) > 1:
        from hoi_core.errors import InputError
        raise InputError(f"--synthetic {' '.join(syn)}: give one count or bank files, not both")
    if not counts:
        return syn
    import argparse
    try:
        return positive_int(counts[0])
    except argparse.ArgumentTypeError as e:
        from hoi_core.errors import InputError
        raise InputError(f"--synthetic {counts[0]}: {e}") from None


def cmd_segmenter(args) -> int:
    from hoi_core.cli.train import report
    from hoi_core.train.views2d import train_segmenter
    r = train_segmenter(args.dataset, args.out, crop=args.crop, synthetic=_synthetic_arg(args),
                        synthetic_frac=args.synthetic_frac, **_run_args(args))
    report(args, r)
    return 0


def cmd_keypoints(args) -> int:
    from hoi_core.cli.train import report
    from hoi_core.train.views2d import train_keypoints
    r = train_keypoints(args.dataset, args.out, synthetic=_synthetic_arg(args), synthetic_frac=args.synthetic_frac,
                        **_run_args(args))
    report(args, r)
    return 0


def cmd_synth_views(args) -> int:
    import time

    from hoi_core.cli import jsonout
    from hoi_core.errors import InputError
    from hoi_core.objects import CATEGORIES
    from hoi_core.train.synth_views import save_bank, synth_bank
    if not str(args.out).endswith(".npz"):
        raise InputError(f"--out {args.out}: the bank is one .npz file")
    cats = tuple(c.strip() for c in args.categories.split(",") if c.strip()) or None
    for c in cats or ():
        if c not in CATEGORIES:
            raise InputError(f"--categories: unknown category {c!r}; choose from {', '.join(CATEGORIES)}")
    t0 = time.perf_counter()
    bar = None
    if not args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=args.n, desc="synthetic views", unit="view")
    bank = synth_bank(args.n, seed=args.seed, size=args.size, side=args.side, categories=cats,
                      progress=(lambda k: bar.update(1)) if bar else None)
    if bar:
        bar.close()
    save_bank(bank, args.out)
    shown = int(np.isfinite(bank.boxes[:, 0]).sum())
    jsonout.emit(args, {"out": str(args.out), "views": len(bank), "hand_shown": shown, "size": args.size,
                        "seconds": round(time.perf_counter() - t0, 1)},
                 f"synthetic views: {len(bank)} ({shown} show the hand) → {args.out}")
    return 0


def cmd_eval_views2d(args) -> int:
    from hoi_core.models.weights import path as shipped_path
    from hoi_core.train.views2d import eval_views2d
    if args.max_frames is not None and args.max_frames < 1:
        from hoi_core.errors import InputError
        raise InputError(f"--max-frames {args.max_frames}: must be at least 1")
    r = eval_views2d(args.dataset, args.segmenter or shipped_path("segmenter"),
                     args.keypoints or shipped_path("keypoints"), out=args.out,
                     split=None if args.split == "all" else args.split, max_frames=args.max_frames, quiet=True)
    if args.json:
        from hoi_core.cli import jsonout
        from hoi_core.cli.eval import plain
        jsonout.emit(args, plain({**r, "out": None if args.out is None else str(args.out),
                                  "file": None if args.out is None else str(Path(args.out) / "views2d.json")}))
        return 0
    print(json.dumps(r, indent=1))
    return 0
