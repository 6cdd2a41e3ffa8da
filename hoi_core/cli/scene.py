"""``hoi scene sample``: sample one hand-object frame into a SceneSpec (+ meshes, textures)."""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_int, renamed_option

import os


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "scene", "scene descriptions (SceneSpec): sample and check")
    p = g.add_parser("sample", help="sample one frame: object, grasp, hand, table, clutter, lights, cameras",
                     description="Sample one hand-object frame from a seed and write its SceneSpec "
                                 "(scene.json) with the meshes beside it (hand.npz, object.npz, "
                                 "distractor_XX.npz) and the pictures it uses in textures/.")
    p.add_argument("--seed", type=non_negative_int, default=0, help="frame seed (default 0)")
    renamed_option(p, "--cameras", "--views", type=positive_int, default=None,
                   help="number of cameras (default 8 for dexycb, 1 for obman)")
    p.add_argument("--rig", choices=("dexycb", "obman"), default="dexycb")
    p.add_argument("--clutter", default="0", metavar="N|MIN..MAX", help="distractor objects (e.g. 2 or 0..3)")
    p.add_argument("--category", action="append", default=None, metavar="NAME",
                   help="object category (repeatable; groups obman/unseen/all; default obman)")
    p.add_argument("--object", dest="mesh", action="append", default=None, metavar="MESH",
                   help="a mesh file to use as the object (repeatable)")
    p.add_argument("--side", choices=("right", "left", "random"), default="right")
    p.add_argument("--width", type=positive_int, default=256)
    p.add_argument("--height", type=positive_int, default=256)
    p.add_argument("--samples", type=positive_int, default=16, help="Cycles samples recorded in the spec")
    p.add_argument("--no-denoise", action="store_true")
    p.add_argument("--no-table", action="store_true")
    p.add_argument("--grasp-quality", choices=("fast", "full"), default="fast")
    p.add_argument("--out", required=True, help="the scene.json to write (meshes go beside it)")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_sample)

    c = g.add_parser("check", help="validate a SceneSpec file and the meshes it references")
    c.add_argument("scene", help="scene.json")
    jsonout.add(c)
    c.set_defaults(func=run_check)


def run_sample(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.scene import job as J
    from hoi_core.scene.plan import export_textures
    from hoi_core.scene.sample import SceneSettings, compose_scene

    if args.seed < 0:
        raise InputError(f"--seed: must be >= 0, got {args.seed}")
    views = args.cameras if args.cameras is not None else (8 if args.rig == "dexycb" else 1)
    if views < 1:
        raise InputError(f"--cameras: must be >= 1, got {views}")
    if min(args.width, args.height) < 8:
        raise InputError(f"--width/--height: at least 8 pixels, got {args.width}x{args.height}")
    if args.samples < 1:
        raise InputError(f"--samples: must be >= 1, got {args.samples}")
    clutter = J.parse_int_range(args.clutter, "--clutter")
    from hoi_core.scene.sample import MAX_CLUTTER

    if clutter[1] > MAX_CLUTTER:
        raise InputError(f"--clutter: at most {MAX_CLUTTER} distractors per frame, got {args.clutter}")
    cats = J.expand_categories(None, "--category", args.category) if args.category else ()
    meshes = tuple(args.mesh or ())
    for m in meshes:
        if not os.path.isfile(m):
            raise InputError(f"--object: mesh file not found: {m}")
    if not cats and not meshes:
        cats = J.expand_categories(None, "--category", ["obman"])
    out = os.path.abspath(args.out)
    if not out.endswith(".json"):
        raise InputError(f"--out: name the scene .json file to write, got {args.out}")
    st = SceneSettings(views=views, width=args.width, height=args.height, rig=args.rig,
                       distance=(0.5, 1.2) if args.rig == "dexycb" else (0.35, 0.6),
                       clutter=clutter, categories=cats, mesh_files=meshes, side=args.side,
                       table=not args.no_table, samples=args.samples, denoise=not args.no_denoise,
                       grasp_fast=args.grasp_quality == "fast")
    d = os.path.dirname(out)
    from hoi_core import atomic

    # compose into a temporary folder; move the files into place only when all are written (the
    # scene file last, under its --out name)
    with atomic.staging_dir(d, ".scene-sample-") as tmp:
        spec = compose_scene(args.seed, st, out_dir=tmp,
                             scene_id=os.path.splitext(os.path.basename(out))[0], write=True)
        export_textures(spec, os.path.join(d, "textures"))
        atomic.move_into(tmp, d, rename={"scene.json": os.path.basename(out)})
    m = spec["meta"]
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"out": out, "seed": args.seed, "category": spec["object"]["category"],
                        "object": spec["object"]["id"], "side": spec["hand"]["side"], "placement": m["placement"],
                        "distractors": len(spec["distractors"]), "cameras": len(spec["cameras"])},
                 f"wrote {out}: {spec['object']['category']} ({spec['object']['id']}), {spec['hand']['side']} hand "
                 f"{m['placement']}, {len(spec['distractors'])} distractor(s), {len(spec['cameras'])} camera(s)")
    return 0


def run_check(args) -> int:
    from hoi_core.scene import spec as S

    s = S.load(args.scene, check_meshes=True)
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"scene": args.scene, "valid": True, "version": s["version"], "cameras": len(s["cameras"]),
                        "distractors": len(s["distractors"])},
                 f"{args.scene}: valid SceneSpec v{s['version']} ({len(s['cameras'])} cameras, "
                 f"{len(s['distractors'])} distractors)")
    return 0
