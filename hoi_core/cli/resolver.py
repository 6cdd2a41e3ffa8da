"""``hoi dataset hull-bank`` (hull → object TSDF training pairs, no rendering) and ``hoi train resolver``.

See hoi_core/train/hull_bank.py (what a sample is, the shard layout) and hoi_core/train/resolver.py
(the trainer); the model is hoi_core/models/resolver.py.
"""
from __future__ import annotations

from hoi_core.cli.args import (non_negative_int, positive_float, positive_int, probability, renamed_option,
                               torch_device)

import sys


def _pair(text: str, name: str, kind=int):
    from hoi_core.errors import InputError

    try:
        parts = [kind(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"--{name} {text!r}: expected MIN,MAX (e.g. 2,8)") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise InputError(f"--{name} {text!r}: expected MIN,MAX")
    return tuple(parts)


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "inspect and post-process rendered datasets")
    p = g.add_parser("hull-bank", help="hull → object TSDF pairs for the resolver (ray casting, no rendering)",
                     description="Write N training pairs for the hull resolver: scenes from the training frames "
                                 "of --templates (or new sdf-bank-style hand-object pairs placed like them), seen "
                                 "by random DexYCB-like rigs, labels by ray casting with segmentation-like damage, "
                                 "the occlusion-aware hull on the 64³ hand grid and the object's TSDF. Packed "
                                 "into float16 .npz shards; resumable; see hoi_core/train/hull_bank.py.")
    p.add_argument("--templates", action="append", required=True, metavar="DATASET",
                   help="rendered dataset whose training frames supply scenes (repeatable)")
    p.add_argument("--out", required=True, help="bank folder (bank.json, shards/shard_*.npz)")
    p.add_argument("--n", type=positive_int, required=True, help="number of samples")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--res", type=int, default=64, help="grid resolution (default 64, the resolver's)")
    renamed_option(p, "--cameras", "--views", default="2,8", metavar="MIN,MAX",
                   help="cameras per sample (default 2,8)")
    p.add_argument("--size", default="192,256", metavar="MIN,MAX", help="square image side in px (default 192,256)")
    p.add_argument("--new-object-prob", type=probability, default=0.5,
                   help="probability of a new procedural pair instead of the template's own (default 0.5)")
    p.add_argument("--categories", default="", help="comma-separated categories of new objects (default: ObMan)")
    p.add_argument("--corrupt-prob", type=probability, default=0.6, help="per-view probability of label damage")
    p.add_argument("--template-split", default="train", help="split of the template frames (default train)")
    p.add_argument("--shard-size", type=positive_int, default=32, help="samples per shard file (default 32)")
    p.add_argument("--shard", default="0/1", metavar="i/n", help="write only shards with index %% n == i")
    p.add_argument("--no-progress", action="store_true")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_hull_bank)

    t = group(sub, "train", "train the models (P-VQ-VAE autoencoders, SVHO classifier)")
    p = t.add_parser("resolver", help="train the hull resolver (hull → object TSDF, 3D UNet)",
                     description="Train the 3D UNet that turns the occlusion-aware hull (+ the hand's TSDF) into "
                                 "the object's TSDF, on `hoi dataset hull-bank` folders.")
    p.add_argument("--bank", required=True, action="append", help="hull bank folder (repeatable)")
    p.add_argument("--out", required=True, help="run folder: model.safetensors, train_state.safetensors, log.jsonl")
    p.add_argument("--config", default="cpu", help="preset: cpu (default), tiny")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one config field (repeatable)")
    p.add_argument("--steps", type=positive_int, default=1000, help="total optimisation steps (default 1000)")
    p.add_argument("--batch", type=positive_int, default=4)
    p.add_argument("--lr", type=positive_float, default=2e-3)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--val", type=non_negative_int, default=16, help="samples held out for validation (default 16)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--ckpt-every", type=positive_int, default=100, help="write checkpoints (and validate) every N steps")
    p.add_argument("--log-every", type=positive_int, default=10)
    p.add_argument("--device", type=torch_device, default="auto", help="auto (cuda if available), cpu, cuda")
    p.add_argument("--threads", type=non_negative_int, default=0, help="torch CPU threads (0 = torch's default)")
    p.add_argument("--quiet", action="store_true")
    jsonout.add(p)
    p.set_defaults(func=run_train_resolver)


def run_hull_bank(args) -> int:
    from hoi_core.scene.plan import parse_shard
    from hoi_core.train.hull_bank import HullBankSettings, build_hull_bank

    k, m = parse_shard(args.shard)
    cats = tuple(c.strip() for c in args.categories.split(",") if c.strip())
    st = HullBankSettings(res=args.res, views=_pair(args.cameras, "cameras"), size=_pair(args.size, "size"),
                          new_object_prob=args.new_object_prob, categories=cats, corrupt_prob=args.corrupt_prob,
                          template_split=args.template_split, templates=tuple(args.templates))
    rep = build_hull_bank(args.out, args.n, seed=args.seed, settings=st, shard=(k, m), shard_size=args.shard_size,
                          progress=not args.no_progress)
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"out": str(args.out), "written": rep["written"], "skipped": rep["skipped"],
                        "redrawn": rep["redrawn"], "failed": len(rep["failed"]),
                        "failed_samples": [int(i) for i in rep["failed"]], "shard": [k, m], "shards": rep["shards"], "n": rep["n"]},
                 f"hull bank: {rep['written']} shards written, {rep['skipped']} already done, {rep['redrawn']} samples "
                 f"redrawn, {len(rep['failed'])} failed (process {k}/{m}, {rep['shards']} shards, {rep['n']} samples)")
    for sid in rep["failed"][:20]:
        print(f"  failed sample {sid} (see failures.jsonl)", file=sys.stderr)
    return 1 if rep["failed"] else 0


def run_train_resolver(args) -> int:
    from hoi_core.cli.train import _overrides, _threads, check_common, report
    from hoi_core.train.resolver import train_resolver

    check_common(args)
    _threads(args.threads)
    r = train_resolver(args.bank, args.out, preset=args.config, steps=args.steps, batch=args.batch, lr=args.lr,
                       seed=args.seed, resume=args.resume, ckpt_every=args.ckpt_every, log_every=args.log_every,
                       device=args.device, quiet=args.quiet, overrides=_overrides(args.set), val=args.val)
    report(args, r)
    return 0
