"""The G-HOP prior's commands (docs/ghop.md):

``hoi dataset grasp-bank``  hand-object grasps of new procedural objects, the prior's training data
                            (hoi_core.train.grasp_bank);
``hoi train ghop-ae``       the object autoencoder; ``hoi train ghop``: the denoiser (hoi_core.train.ghop);
``hoi prior sample``        category-conditioned hand-object pairs from the prior, as Result folders
                            (hoi_core.prior.sample).
"""
from __future__ import annotations

import sys

from hoi_core.cli.args import non_negative_float, non_negative_int, positive_int


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "inspect and post-process rendered datasets")
    p = g.add_parser("grasp-bank", help="grasps of new procedural objects for the G-HOP prior (no rendering)",
                     description="Draw N new procedural objects (seeded by --seed and the object's index), "
                                 "synthesise --grasps grasps of each with `hoi grasp`'s optimiser (fast settings, "
                                 "no simulation) and write, per object, the object's TSDF in the hand frame of "
                                 "every grasp with the hand's pose and shape (objects/<id>.npz). The folder is "
                                 "what `hoi train ghop --bank` reads. Resumable; --shard splits the objects.")
    p.add_argument("--out", required=True, help="bank folder (bank.json, objects/<id>.npz)")
    p.add_argument("--n", type=positive_int, required=True, help="number of objects")
    p.add_argument("--grasps", type=positive_int, default=6, help="grasps per object (default 6)")
    p.add_argument("--res", type=int, default=64, help="grid resolution (default 64)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--categories", default="", help="comma-separated object categories (default: all)")
    p.add_argument("--shard", default="0/1", metavar="i/n", help="write only objects with index %% n == i")
    p.add_argument("--no-progress", action="store_true")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_bank)

    g = group(sub, "train", "train the models (P-VQ-VAE autoencoders, SVHO classifier, iHOI)")
    p = g.add_parser("ghop-ae", help="train the G-HOP prior's object autoencoder on grasp banks",
                     description="Train the convolutional object autoencoder (64³ TSDF -> 16³×4 latent) of the "
                                 "G-HOP prior on the object TSDFs of grasp banks (docs/ghop.md).")
    _train_args(p, steps=1500, batch=8, lr=1e-3)
    p.set_defaults(func=run_train_ae)
    p = g.add_parser("ghop", help="train the G-HOP prior's denoiser on grasp banks",
                     description="Train the 3D UNet denoiser of the G-HOP prior on interaction grids (object "
                                 "latents of --ae + the hand's skeletal distance field), category-conditioned "
                                 "with classifier-free guidance (docs/ghop.md).")
    _train_args(p, steps=3000, batch=8, lr=2e-4, config=False)
    p.add_argument("--ae", help="object autoencoder (model.safetensors of `hoi train ghop-ae`); not with --resume")
    p.add_argument("--theta-jitter", type=non_negative_float, default=0.05,
                   help="articulation noise: U(±x) rad per joint angle (default 0.05)")
    p.add_argument("--object-jitter", type=non_negative_float, default=0.003,
                   help="object translation noise σ in metres (default 0.003)")
    p.add_argument("--ema", type=non_negative_float, default=0.999, help="weight-averaging decay (default 0.999)")
    p.set_defaults(func=run_train)

    g = group(sub, "prior", "the G-HOP hand-object interaction prior (docs/ghop.md)")
    p = g.add_parser("sample", help="category-conditioned hand-object pairs from the prior, as Result folders",
                     description="Draw --n interaction grids of --category by DDIM with classifier-free guidance, "
                                 "decode the object (marching cubes) and fit the built-in hand to the sampled "
                                 "skeletal field; write DIR/<k>/ Result folders (import them with the add-on or "
                                 "`hoi result show`) and DIR/summary.json (diversity, contact, penetration).")
    p.add_argument("--category", required=True, help="object category (see `hoi objects list`)")
    p.add_argument("--n", type=positive_int, default=8, help="number of samples (default 8)")
    p.add_argument("--out", required=True, help="output folder (DIR/000 ... and DIR/summary.json)")
    p.add_argument("--checkpoint", help="a `hoi train ghop` checkpoint (default: the shipped prior)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--steps", type=positive_int, default=50, help="DDIM steps (default 50)")
    p.add_argument("--guidance", type=non_negative_float, default=2.0,
                   help="classifier-free guidance weight (0 = unconditional, 1 = conditional; default 2)")
    p.add_argument("--fit-steps", type=positive_int, default=300, help="Adam steps of the hand fit (default 300)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    jsonout.add(p)
    p.set_defaults(func=run_sample)


def run_sample(args) -> int:
    from hoi_core.prior.sample import sample_to_dir
    s = sample_to_dir(args.out, args.category, n=args.n, checkpoint=args.checkpoint, seed=args.seed,
                      steps=args.steps, guidance=args.guidance, fit_steps=args.fit_steps, overwrite=args.overwrite)
    from hoi_core.cli import jsonout
    pen = s["mean_max_penetration_mm"]
    jsonout.emit(args, {k: v for k, v in s.items() if k != "samples"} | {"out": str(args.out)},
                 f"{s['n']} samples of {s['category']} in {args.out}: diversity "
                 f"{s['diversity_hand_vertex_std_cm']:.2f} cm (hand-vertex std), contact ratio {s['contact_ratio']:.2f}, "
                 f"mean max penetration {'-' if pen is None else f'{pen:.1f} mm'}, {s['object_empty']} empty objects, "
                 f"{s['seconds_per_sample']:.2f} s/sample")
    return 0


def _train_args(p, steps: int, batch: int, lr: float, config: bool = True) -> None:
    from hoi_core.cli.train import trainer_options
    p.add_argument("--bank", required=True, action="append", help="grasp bank folder (repeatable)")
    p.add_argument("--limit", type=positive_int, help="use only the first N kept grasps")
    trainer_options(p, steps, batch, lr, config=config, split=False, ddp=False,
                    config_help="preset: cpu (default, sized for 2 CPU cores) or tiny")


def _setup(args) -> dict:
    from hoi_core.cli.train import _overrides, _threads
    _threads(args.threads)
    return dict(steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed, resume=args.resume,
                ckpt_every=args.ckpt_every, log_every=args.log_every, device=args.device,
                overrides=_overrides(args.set), quiet=args.quiet, limit=args.limit)


def run_train_ae(args) -> int:
    from hoi_core.train.ghop import train_ghop_ae
    r = train_ghop_ae(args.bank, args.out, preset=args.config, **_setup(args))
    from hoi_core.cli.train import report
    report(args, r)
    return 0


def run_train(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.train.ghop import train_ghop
    if args.resume and args.ae:
        raise InputError("--ae: a resumed run keeps its autoencoder; drop --ae")
    if not args.ema < 1:
        raise InputError(f"--ema {args.ema}: must be < 1")
    r = train_ghop(args.bank, args.ae, args.out, theta_jitter=args.theta_jitter, object_jitter=args.object_jitter,
                   ema=args.ema, **_setup(args))
    from hoi_core.cli.train import report
    report(args, r)
    return 0


def run_bank(args) -> int:
    from hoi_core.cli.args import parse_shard
    from hoi_core.train.grasp_bank import GraspBankSettings, build_grasp_bank

    k, m = parse_shard(args.shard)
    cats = tuple(c.strip() for c in args.categories.split(",") if c.strip())
    st = GraspBankSettings(res=args.res, categories=cats, grasps=args.grasps)
    rep = build_grasp_bank(args.out, args.n, seed=args.seed, settings=st, shard=(k, m),
                           progress=not args.no_progress)
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"out": str(args.out), "written": rep["written"], "samples": rep["samples"],
                        "skipped": rep["skipped"], "failed": len(rep["failed"]),
                        "failures": [{"id": sid, "reason": str(reason)} for sid, reason in rep["failed"]],
                        "shard": [k, m], "n": rep["n"]},
                 f"grasp bank: {rep['written']} objects written ({rep['samples']} grasps), {rep['skipped']} already "
                 f"done, {len(rep['failed'])} failed (shard {k}/{m} of {rep['n']} objects)")
    for sid, reason in rep["failed"][:20]:
        print(f"  failed {sid}: {reason}", file=sys.stderr)
    return 1 if rep["failed"] else 0
