"""``hoi train ae`` (P-VQ-VAE per part), ``hoi train svho`` (the per-view classifier) and ``hoi train ihoi``.

All three also train data-parallel: ``torchrun --nproc_per_node N -m hoi_core train ae ... --ddp``
(:mod:`hoi_core.train.ddp`; ``--batch`` is then the global batch).
"""
from __future__ import annotations

from hoi_core.cli.args import non_negative_float, non_negative_int, positive_float, positive_int, torch_device

import argparse
import json

from hoi_core.errors import InputError


def _overrides(items) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise InputError(f"--set {it!r}: expected KEY=VALUE (e.g. --set K=256)")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def _common(p: argparse.ArgumentParser, steps: int):
    p.add_argument("--dataset", required=True, action="append",
                   help="rendered dataset folder (with frames/*/sdf_<res>.npz); repeat to train on several "
                        "(for `train ae` also an `hoi dataset sdf-bank` folder)")
    _common_no_dataset(p, steps)
    p.add_argument("--init", metavar="CKPT",
                   help="fine-tune: start from this checkpoint's weights (train ae: a P-VQ-VAE or an SVHO "
                        "checkpoint, whose autoencoder of --part is used; train svho: an SVHO checkpoint)")


def _common_no_dataset(p: argparse.ArgumentParser, steps: int, batch: int = 8, lr: float = 1e-3):
    """The options every trainer shares (run folder, preset, schedule, resume, device, threads)."""
    trainer_options(p, steps, batch, lr)


def trainer_options(p: argparse.ArgumentParser, steps: int, batch: int = 8, lr: float = 1e-3, *, config: bool = True,
                    split: bool = True, ddp: bool = True,
                    config_help: str = "preset: cpu (default, sized for 2 CPU cores), paper, tiny") -> None:
    """The trainers' shared options (``hoi train ...``, also the G-HOP trainers of hoi_core.cli.prior, which read
    grasp banks, not splits, and do not train data-parallel)."""
    p.add_argument("--out", required=True, help="run folder: model.safetensors, train_state.safetensors, log.jsonl")
    if config:
        p.add_argument("--config", default="cpu", help=config_help)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one config field (repeatable)")
    p.add_argument("--steps", type=positive_int, default=steps, help=f"total optimisation steps (default {steps})")
    p.add_argument("--batch", type=positive_int, default=batch)
    p.add_argument("--lr", type=positive_float, default=lr)
    p.add_argument("--seed", type=non_negative_int, default=0)
    if split:
        p.add_argument("--split", default="train", help="dataset split to train on ('all' for every frame)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--ckpt-every", type=positive_int, default=200, help="write checkpoints every N steps")
    p.add_argument("--log-every", type=positive_int, default=20)
    p.add_argument("--device", type=torch_device, default="auto", help="auto (cuda if available), cpu, cuda")
    p.add_argument("--threads", type=non_negative_int, default=0, help="torch CPU threads (0 = torch's default)")
    p.add_argument("--quiet", action="store_true")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    if ddp:
        p.add_argument("--ddp", action="store_true",
                       help="data-parallel training, one process per worker: start the command with "
                            "`torchrun --nproc_per_node N -m hoi_core train ...`; --batch is the global batch "
                            "(divisible by the number of processes); Gloo on CPU, NCCL on CUDA "
                            "(train ae, svho and ihoi)")


def check_common(args) -> None:
    """Clear errors for out-of-range shared options (before any data is read)."""
    import math
    if args.steps < 1:
        raise InputError(f"--steps {args.steps}: must be at least 1")
    if args.batch < 1:
        raise InputError(f"--batch {args.batch}: must be at least 1")
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise InputError(f"--lr {args.lr}: must be a positive finite number")
    if args.seed < 0:
        raise InputError(f"--seed {args.seed}: must be >= 0")
    if args.ckpt_every < 1 or args.log_every < 1:
        raise InputError("--ckpt-every and --log-every must be at least 1")
    if args.threads < 0:
        raise InputError(f"--threads {args.threads}: must be >= 0")
    if args.device not in ("auto", "cpu") and not args.device.startswith("cuda"):
        raise InputError(f"--device {args.device!r}: choose auto, cpu or cuda[:N]")
    if getattr(args, "ddp", False) and not getattr(args, "ddp_supported", False):
        from hoi_core.train.ddp import SUPPORTED
        name = getattr(args, "train_command", None) or "this trainer"
        raise InputError(f"--ddp: `hoi train {name}` does not support data-parallel training yet "
                         f"(supported: {', '.join(f'train {t}' for t in SUPPORTED)}); drop --ddp")


def register(sub):
    from hoi_core.cli.main import group
    g = group(sub, "train", "train the models (P-VQ-VAE autoencoders, SVHO classifier, iHOI)")
    p = g.add_parser("ae", help="train a P-VQ-VAE on one part's TSDFs",
                     description="Train the patchwise VQ-VAE on frames/*/sdf_<res>.npz of one part.")
    _common(p, 2000)
    p.add_argument("--part", required=True, choices=["hand", "object"])
    p.set_defaults(func=cmd_ae, ddp_supported=True)
    p = g.add_parser("svho", help="train the SVHO per-view classifier (single view)",
                     description="Train SVHO on (view, latent cube) pairs; targets come from the two autoencoders.")
    _common(p, 3000)
    p.add_argument("--ae-hand", help="trained hand P-VQ-VAE checkpoint (model.safetensors of `hoi train ae --part hand`)")
    p.add_argument("--ae-object", help="trained object P-VQ-VAE checkpoint")
    p.add_argument("--backbone", help="optional torchvision-format resnet18 weights (.safetensors; resnet_width 64)")
    p.add_argument("--jitter", type=non_negative_float, default=0.15, help="brightness/contrast/colour jitter amplitude (0 = off)")
    p.add_argument("--crop-jitter", type=non_negative_float, default=0.0,
                   help="random crop scale/shift around the grid, as a fraction of the crop (0 = off; 0.1 typical)")
    p.set_defaults(func=cmd_svho, ddp_supported=True)
    p = g.add_parser("ihoi", help="train iHOI (object SDF from image crops + hand articulation)",
                     description="Train the iHOI network on rendered views: exact object SDF samples per frame "
                                 "(computed once, frames/<id>/sdf_samples_<n>.npz), the annotated hand with "
                                 "articulation and wrist noise, crop and colour augmentation (docs/ihoi.md).")
    p.add_argument("--dataset", required=True, action="append", help="rendered dataset folder (repeatable)")
    _common_no_dataset(p, 4000, lr=5e-4)
    p.add_argument("--init", metavar="CKPT", help="fine-tune from an iHOI checkpoint (its config is used)")
    p.add_argument("--backbone", help="optional torchvision-format resnet18 weights (.safetensors; --set resnet_width=64)")
    p.add_argument("--samples", type=positive_int, default=20000, help="SDF samples per frame (default 20000)")
    p.add_argument("--jitter", type=non_negative_float, default=0.25, help="colour jitter amplitude (0 = off)")
    p.add_argument("--crop-jitter", type=non_negative_float, default=0.1, help="crop scale/shift jitter (0 = off)")
    p.add_argument("--theta-jitter", type=non_negative_float, default=0.1,
                   help="articulation noise: U(±x) rad per joint angle (iHOI: 0.1)")
    p.add_argument("--wrist-rot-deg", type=non_negative_float, default=5.0,
                   help="wrist-frame noise: rotation σ per axis in degrees (default 5)")
    p.add_argument("--wrist-trans", type=non_negative_float, default=0.01,
                   help="wrist-frame noise: translation σ per axis in metres (default 0.01)")
    p.set_defaults(func=cmd_ihoi, ddp_supported=True)


def _threads(n):
    if n:
        import torch
        torch.set_num_threads(n)


def cmd_ae(args) -> int:
    from hoi_core.train.ae import train_ae
    check_common(args)
    _threads(args.threads)
    r = train_ae(args.dataset, args.part, args.out, preset=args.config, steps=args.steps, batch=args.batch,
                 lr=args.lr, seed=args.seed, split=None if args.split == "all" else args.split,
                 resume=args.resume, ckpt_every=args.ckpt_every, log_every=args.log_every,
                 device=args.device, overrides=_overrides(args.set), quiet=args.quiet,
                 init=args.init, ddp=args.ddp)
    report(args, r)
    return 0


def cmd_svho(args) -> int:
    from hoi_core.train.svho import train_svho
    check_common(args)
    _threads(args.threads)
    r = train_svho(args.dataset, args.ae_hand, args.ae_object, args.out, preset=args.config, steps=args.steps,
                   batch=args.batch, lr=args.lr, seed=args.seed, split=None if args.split == "all" else args.split,
                   resume=args.resume, ckpt_every=args.ckpt_every, log_every=args.log_every, device=args.device,
                   backbone=args.backbone, overrides=_overrides(args.set), jitter=args.jitter,
                   crop_jitter=args.crop_jitter, quiet=args.quiet, init=args.init, ddp=args.ddp)
    report(args, r)
    return 0


def cmd_ihoi(args) -> int:
    from hoi_core.train.ihoi import train_ihoi
    check_common(args)
    _threads(args.threads)
    r = train_ihoi(args.dataset, args.out, preset=args.config, steps=args.steps, batch=args.batch, lr=args.lr,
                   seed=args.seed, split=None if args.split == "all" else args.split, resume=args.resume,
                   ckpt_every=args.ckpt_every, log_every=args.log_every, device=args.device, backbone=args.backbone,
                   overrides=_overrides(args.set), jitter=args.jitter, crop_jitter=args.crop_jitter,
                   theta_jitter=args.theta_jitter, wrist_rot_deg=args.wrist_rot_deg, wrist_trans=args.wrist_trans,
                   n_samples=args.samples, quiet=args.quiet, init=args.init, ddp=args.ddp)
    report(args, r)
    return 0


def report(args, r: dict) -> None:
    """A trainer's last line, ``checkpoint: PATH (step N)``, or with --json its object: the run folder, the
    model, the steps done, the last logged training line of log.jsonl (step, losses, samples/s) and, where
    the trainer validates, its last validation figures. Rank 0 of a data-parallel run reports alone."""
    from pathlib import Path

    from hoi_core.cli import jsonout

    if r.get("rank"):
        if args.json:
            jsonout.quiet_rank()    # rank 0 prints the run's summary; the others print nothing
        return
    if not args.json:
        print(f"checkpoint: {r['checkpoint']} (step {r['step']})")
        return
    from hoi_core.train.common import LOG

    out = Path(args.out)
    last = None
    try:
        with open(out / LOG) as f:
            for line in f:
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue
                if isinstance(rec, dict) and "samples_per_s" in rec:   # a training line, not a validation one
                    last = rec
    except OSError:
        pass
    obj = {"out": str(out), "model": str(r["checkpoint"]), "steps": int(r["step"]), "last_log": last}
    if "val" in r:
        obj["val"] = r["val"]
    from hoi_core.cli.eval import plain

    jsonout.emit(args, plain(obj))
