"""``hoi objects``: sample procedural objects, list categories, repair user meshes."""
from __future__ import annotations

from hoi_core.cli.args import REMESH_RES, non_negative_int, positive_float, positive_int, remesh_res

import os


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "objects", "procedural objects and user meshes")
    p = g.add_parser("sample", help="sample procedural objects (.ply + .npz + manifest.json)")
    p.add_argument("--category", default="bottle",
                   help="a category (see `hoi objects list`), 'obman', 'unseen' or 'all'")
    p.add_argument("--n", type=positive_int, default=5, help="objects per category")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--out", required=True, help="output folder")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_sample)

    p = g.add_parser("list", help="list the procedural categories and their size ranges")
    jsonout.add(p)
    p.set_defaults(func=run_list)

    p = g.add_parser("repair", help="load a user mesh, repair it to a closed surface, normalise, save")
    p.add_argument("mesh", help="OBJ, PLY, STL, OFF, GLB/glTF or .npz mesh")
    p.add_argument("--out", required=True, help="output path (.ply or .npz; both are written for other suffixes)")
    p.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"], help="length unit of the file")
    p.add_argument("--center", default="none", choices=["none", "bbox", "centroid", "ground"])
    p.add_argument("--scale-to", type=positive_float, default=None, help="longest side in metres after scaling")
    p.add_argument("--remesh", default="auto", choices=["auto", "always", "never"])
    p.add_argument("--res", type=remesh_res, default=96,
                   help=f"voxels along the longest side when remeshing ({REMESH_RES[0]}..{REMESH_RES[1]}, default 96)")
    jsonout.add(p)
    p.set_defaults(func=run_repair)


def _categories(arg: str) -> tuple[str, ...]:
    from hoi_core.errors import InputError
    from hoi_core.objects import CATEGORIES, OBMAN_CATEGORIES, UNSEEN_CATEGORIES

    if arg == "all":
        return CATEGORIES
    if arg == "obman":
        return OBMAN_CATEGORIES
    if arg == "unseen":
        return UNSEEN_CATEGORIES
    cats = tuple(c.strip().replace("-", "_").replace(" ", "_") for c in arg.split(","))
    for c in cats:
        if c not in CATEGORIES:
            raise InputError(f"--category: unknown category {c!r}; choose from {', '.join(CATEGORIES)}, "
                             "obman, unseen or all")
    return cats


def object_seed(seed: int, category: str, i: int):
    """The seed sequence of object ``i`` of ``category`` (so --n 5 is a prefix of --n 10)."""
    from hoi_core.objects import CATEGORIES

    return [int(seed), CATEGORIES.index(category), int(i)]


def run_sample(args) -> int:
    import numpy as np

    from hoi_core.errors import InputError
    from hoi_core.objects import io, sample_object

    if args.n < 1:
        raise InputError(f"--n must be at least 1, got {args.n}")
    cats = _categories(args.category)
    objs = [sample_object(c, np.random.default_rng(object_seed(args.seed, c, i)))
            for c in cats for i in range(args.n)]
    os.makedirs(args.out, exist_ok=True)
    entries = []
    for o in objs:
        paths = io.save_object(o, os.path.join(args.out, o.id))
        e = o.manifest()
        e["ply"], e["npz"] = os.path.basename(paths["ply"]), os.path.basename(paths["npz"])
        entries.append(e)
    manifest = {"format": "hoi-objects", "version": 1, "seed": args.seed,
                "frame": "o: metres, +z up, resting on z=0, x-y bounding box centred",
                "objects": entries}
    io.save_json(manifest, os.path.join(args.out, "manifest.json"))
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"out": args.out, "manifest": os.path.join(args.out, "manifest.json"), "n": len(objs),
                        "objects": [{"id": e["id"], "category": e["category"], "ply": e["ply"], "npz": e["npz"]}
                                    for e in entries]},
                 f"wrote {len(objs)} objects to {args.out}")
    return 0


def run_list(args) -> int:
    from hoi_core.objects import CATEGORIES, OBMAN_CATEGORIES
    from hoi_core.objects.procedural import RANGES

    if args.json:
        from hoi_core.cli import jsonout
        jsonout.emit(args, {"categories": [
            {"category": c, "split": "obman" if c in OBMAN_CATEGORIES else "unseen",
             "longest_side_cm": [round(RANGES[c]["max"][0] * 100, 6), round(RANGES[c]["max"][1] * 100, 6)],
             "shortest_side_cm": [round(RANGES[c]["min"][0] * 100, 6), round(RANGES[c]["min"][1] * 100, 6)]}
            for c in CATEGORIES]})
        return 0
    print(f"{'category':<16}{'split':<8}{'longest side (cm)':>20}{'shortest side (cm)':>20}")
    for c in CATEGORIES:
        r = RANGES[c]
        split = "obman" if c in OBMAN_CATEGORIES else "unseen"
        print(f"{c:<16}{split:<8}{r['max'][0]*100:>9.1f} - {r['max'][1]*100:<8.1f}{r['min'][0]*100:>9.1f} - {r['min'][1]*100:<8.1f}")
    return 0


def run_repair(args) -> int:
    from pathlib import Path

    from hoi_core.objects import io

    obj = io.load_mesh(args.mesh, units=args.units, center=None if args.center == "none" else args.center,
                       scale_to=args.scale_to, remesh=args.remesh, remesh_res=args.res)
    out = Path(args.out)
    if out.suffix.lower() == ".ply":
        io.save_ply(obj.vertices, obj.faces, out)
        written = [out]
    elif out.suffix.lower() == ".npz":
        io.save_npz(obj.vertices, obj.faces, out)
        written = [out]
    else:
        written = list(io.save_object(obj, out).values())
    steps = "; ".join(obj.params["repair"]) or "nothing to repair"
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"mesh": args.mesh, "repair": list(obj.params["repair"]), "vertices": len(obj.vertices),
                        "faces": len(obj.faces), "extent_m": [float(x) for x in obj.extents],
                        "written": [str(w) for w in written]},
                 f"{args.mesh}: {steps}; {len(obj.vertices)} vertices, {len(obj.faces)} faces, "
                 f"extent {[round(float(x), 4) for x in obj.extents]} m -> {', '.join(map(str, written))}")
    return 0
