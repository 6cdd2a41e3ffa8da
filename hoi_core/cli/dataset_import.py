"""``hoi dataset import dexycb|ho3d|obman:PATH --out DIR``: a real dataset in our layout."""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_int


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "rendered datasets: validate, compute SDF grids")
    p = g.add_parser(
        "import", help="import DexYCB, HO-3D or ObMan (published layouts) into our dataset layout",
        description="Read KIND:PATH (dexycb, ho3d or obman, in the layout its authors publish) and write the "
                    "split's frames in our layout (format version 2 fields the dataset has), converting cameras, "
                    "joint orders, units and pixel conventions (docs/real-datasets.md). OUT is written to a "
                    "temporary folder and moved into place when complete. Options may also follow the path: "
                    "dexycb:/data/dexycb?select=svho&mano=MANO_RIGHT.pkl.")
    p.add_argument("source", metavar="KIND:PATH", help="dexycb:ROOT, ho3d:ROOT or obman:ROOT")
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty; see --overwrite)")
    p.add_argument("--split", default=None,
                   help="dexycb: train|val|test (S0) or s1-test etc. (default test); ho3d: train|evaluation "
                        "(default train); obman: train|val|test (default test)")
    p.add_argument("--mano", default=None, help="MANO_RIGHT.pkl (MANO_LEFT.pkl is looked for beside it) or their "
                                                "folder: gives hand meshes and world-frame MANO parameters")
    p.add_argument("--models", default=None, help="object models: YCB models folder (dexycb default ROOT/models, "
                                                  "ho3d default ROOT/models) or ShapeNetCore.v2 (obman, required)")
    p.add_argument("--select", default=None, choices=("all", "alignsdf", "svho"),
                   help="dexycb frame selection: all (default), alignsdf (right hand, every 5th frame, hand–object "
                        "distance <= 5 mm; needs --mano), svho (alignsdf, then --per-object random frames per object)")
    p.add_argument("--per-object", type=positive_int, default=None, help="svho selection: frames per object (default 100)")
    p.add_argument("--seed", type=non_negative_int, default=None, help="svho selection: seed of the draw (default 0)")
    p.add_argument("--partial", action="store_true",
                   help="dexycb: use the split's subjects that are on disk (the others are listed), not an error")
    p.add_argument("--limit", type=positive_int, default=None, help="import only the first N kept frames")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from hoi_core.cli import jsonout
    from hoi_core.data.real import import_dataset, open_loader, parse_spec, summary_text

    kind, root, opts = parse_spec(args.source)
    for key, val in (("mano", args.mano), ("models", args.models), ("select", args.select),
                     ("per_object", args.per_object), ("seed", args.seed)):
        if val is not None:
            opts[key] = val
    if args.partial:
        opts["partial"] = True
    loader = open_loader(kind, root, args.split, **opts)
    s = import_dataset(loader, args.out, limit=args.limit, overwrite=args.overwrite, progress=not args.no_progress)
    jsonout.emit(args, s, summary_text(s))
    return 0
