"""``hoi train segmenter``, ``hoi train keypoints`` and ``hoi eval views2d``: the 2D networks of the
image-only reconstruction (docs/estimate.md)."""
from __future__ import annotations

from hoi_core.cli.args import positive_int

import json
from pathlib import Path


def register(sub):
    from hoi_core.cli.main import group
    from hoi_core.cli.train import _common_no_dataset

    g = group(sub, "train", "train the models (P-VQ-VAE autoencoders, SVHO classifier)")
    for name, fn, batch, what in (("segmenter", cmd_segmenter, 8, "the 5-class full-image segmenter"),
                                  ("keypoints", cmd_keypoints, 16, "the 21-keypoint hand detector")):
        p = g.add_parser(name, help=f"train {what} (image-only reconstruction)",
                         description=f"Train {what} on rendered datasets (exact mask / joints2d targets).")
        p.add_argument("--dataset", required=True, action="append", help="rendered dataset folder (repeatable)")
        _common_no_dataset(p, 3000, batch=batch, lr=2e-3)
        if name == "segmenter":
            p.add_argument("--crop", type=positive_int, default=160, help="training window side in pixels (default 160)")
        p.add_argument("--init", metavar="CKPT", help=f"fine-tune: start from this {name} checkpoint's weights "
                                                      "(same widths; --config/--set may change the input size)")
        p.set_defaults(func=fn)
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


def cmd_segmenter(args) -> int:
    from hoi_core.cli.train import report
    from hoi_core.train.views2d import train_segmenter
    r = train_segmenter(args.dataset, args.out, crop=args.crop, **_run_args(args))
    report(args, r)
    return 0


def cmd_keypoints(args) -> int:
    from hoi_core.cli.train import report
    from hoi_core.train.views2d import train_keypoints
    r = train_keypoints(args.dataset, args.out, **_run_args(args))
    report(args, r)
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
