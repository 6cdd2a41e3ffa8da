"""``hoi grasp``: synthesise ranked grasps of an object mesh with the hand model.

Output folder (written to a temporary sibling folder first, then moved into place)::

    DIR/object.ply, object.npz          the object (frame o, metres; repaired/normalised as asked)
    DIR/grasps.json                     summary: per grasp rank, quality, wall times (timings), file names; settings
    DIR/grasp_00/hand.ply, hand.npz     the posed hand in the object frame o
    DIR/grasp_00/params.json            hand parameters (global_orient, hand_pose, betas, transl, oTh)
    DIR/grasp_00/quality.json           quality figures (mm, cm³, cm; see hoi_core.grasp.quality)
"""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_float, positive_int

import os


def register(sub) -> None:
    p = sub.add_parser("grasp", help="synthesise grasps of an object mesh (hand + object meshes, params, quality)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--object", help="object mesh (OBJ, PLY, STL, OFF, GLB/glTF, .npz), metres unless --units")
    src.add_argument("--category", help="sample a procedural object of this category instead (seeded by --seed)")
    p.add_argument("--n", type=positive_int, default=5, help="number of grasps")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--side", default="right", choices=["right", "left"])
    p.add_argument("--mano", default=None, help="MANO_RIGHT.pkl / MANO_LEFT.pkl to use instead of the built-in hand")
    p.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"], help="length unit of --object")
    p.add_argument("--center", default="none", choices=["none", "bbox", "centroid", "ground"])
    p.add_argument("--scale-to", type=positive_float, default=None, help="longest side of the object in metres")
    p.add_argument("--fast", action="store_true", help="fewer candidates and iterations")
    p.add_argument("--no-sim", action="store_true", help="skip the pybullet simulation displacement")
    p.add_argument("--method", default="optimise", choices=["optimise", "ghop"],
                   help="initial candidates: optimise (default: approach directions on the surface + hand presets) "
                        "or ghop (score distillation with the G-HOP prior, ranked by the prior's loss; docs/ghop.md); "
                        "the optimisation, scoring and simulation that follow are the same")
    p.add_argument("--prior", metavar="CKPT", help="--method ghop: a `hoi train ghop` checkpoint (default: the shipped one)")
    p.add_argument("--prior-category", metavar="CAT",
                   help="--method ghop with --object: the category the prior is conditioned on (default: "
                        "unconditional); with --category that category is used")
    p.add_argument("--sds-steps", type=positive_int, default=None, help="--method ghop: SDS steps per candidate (default 50)")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def _write_all(out: str, write_fn) -> None:
    """Write into a temporary sibling folder, then move it (or its files) into ``out``."""
    from hoi_core import atomic

    out = os.path.abspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        from hoi_core.errors import InputError

        raise InputError(f"--out {out}: exists and is not a folder")
    with atomic.atomic_dir(out, existing="merge", prefix=f".{os.path.basename(out)}.") as tmp:
        write_fn(tmp)


def run(args) -> int:
    import numpy as np

    from hoi_core.errors import InputError
    from hoi_core.grasp import synthesize_grasps
    from hoi_core.hand import HandModel
    from hoi_core.objects import io, sample_object

    if args.n < 1:
        raise InputError(f"--n must be at least 1, got {args.n}")
    if args.object is not None:
        obj = io.load_mesh(args.object, units=args.units, center=None if args.center == "none" else args.center,
                           scale_to=args.scale_to)
    else:
        from hoi_core.cli.objects import _categories

        cat = _categories(args.category)
        if len(cat) != 1:
            raise InputError("--category: give one category")
        obj = sample_object(cat[0], np.random.default_rng([args.seed, 1]))
    msg = io.graspable_size_error(float(obj.extents.max()), args.object or args.category)
    if msg:
        raise InputError(msg)
    model = HandModel.from_mano(args.mano) if args.mano else HandModel.builtin(args.side)
    if args.method == "ghop":
        from hoi_core.prior.grasp import synthesize_ghop
        from hoi_core.prior.sds import SDSSettings

        pc = args.prior_category if args.object is not None else obj.category
        if args.prior_category is not None and args.object is None:
            raise InputError("--prior-category: only with --object (with --category the prior uses that category)")
        st = SDSSettings(**({"steps": args.sds_steps} if args.sds_steps else {}))
        grasps, _ = synthesize_ghop(obj, pc, n=args.n, rng=args.seed, hand_model=model, checkpoint=args.prior,
                                    fast=args.fast, simulate=not args.no_sim, settings=st)
    else:
        for opt in ("prior", "prior_category", "sds_steps"):
            if getattr(args, opt) is not None:
                raise InputError(f"--{opt.replace('_', '-')}: only with --method ghop")
        grasps = synthesize_grasps(obj, n=args.n, rng=args.seed, hand_model=model, fast=args.fast,
                                   simulate=not args.no_sim)

    def write(d):
        io.save_object(obj, os.path.join(d, "object"))
        summary = {"format": "hoi-grasps", "version": 1, "frame": "o", "seed": args.seed,
                   "object": {**obj.manifest(), "ply": "object.ply", "npz": "object.npz"},
                   "hand": {"model": model.name, "side": model.side}, "fast": bool(args.fast),
                   "method": args.method,
                   "grasps": []}
        for g in grasps:
            gd = os.path.join(d, f"grasp_{g.rank:02d}")
            os.makedirs(gd)
            io.save_ply(g.vertices, model.faces, os.path.join(gd, "hand.ply"))
            io.save_npz(g.vertices, model.faces, os.path.join(gd, "hand.npz"))
            io.save_json(g.params(), os.path.join(gd, "params.json"))
            io.save_json(g.quality, os.path.join(gd, "quality.json"))
            summary["grasps"].append({"rank": g.rank, "folder": os.path.basename(gd), "init": g.init,
                                      "quality": g.quality, "timings": g.timings})
        io.save_json(summary, os.path.join(d, "grasps.json"))

    _write_all(args.out, write)
    n_ok = sum(g.quality["passes_goals"] for g in grasps)
    if args.json:
        from hoi_core.cli import jsonout
        jsonout.emit(args, {"out": args.out, "summary": os.path.join(args.out, "grasps.json"), "method": args.method,
                            "object": {"category": obj.category, "id": obj.id}, "n": len(grasps),
                            "passing": int(n_ok),
                            "grasps": [{"rank": g.rank, "folder": f"grasp_{g.rank:02d}", "init": g.init,
                                        "quality": g.quality} for g in grasps]})
        return 0
    print(f"wrote {len(grasps)} grasps of {obj.category} {obj.id} to {args.out} ({n_ok} pass all goals)")
    for g in grasps:
        q = g.quality
        sim = f"{q['sim_displacement_cm']:.2f} cm" if "sim_displacement_cm" in q else "-"
        print(f"  #{g.rank} {g.init:<7} pen {q['max_penetration_mm']:.2f} mm  vol {q['intersection_volume_cm3']:.2f} cm3  "
              f"contacts {q['n_contact_regions']} ({', '.join(q['contact_regions'])})  "
              f"dist {q['min_distance_mm']:.1f} mm  sim {sim}")
    return 0
