"""``hoi dataset export DIR --format bop|coco --out OUT``: the dataset in the field's layouts."""
from __future__ import annotations

from hoi_core.cli.args import positive_int


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "rendered datasets: validate, compute SDF grids")
    p = g.add_parser("export", help="export a rendered dataset as BOP or COCO",
                     description="Write DIR (format version 2) in the BOP layout (scene_gt/scene_camera/"
                                 "scene_gt_info, rgb, 16-bit depth, mask, mask_visib, object models in mm) or "
                                 "as COCO instance segmentation with the hand's 21 keypoints. OUT is written "
                                 "to a temporary folder and moved into place when complete "
                                 "(docs/dataset-format.md, 'Export').")
    p.add_argument("dir", help="dataset folder (holds dataset.json and index.jsonl)")
    p.add_argument("--format", required=True, choices=("bop", "coco"), help="output layout")
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty; see --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    p.add_argument("--limit", type=positive_int, default=None, help="export only the first N indexed frames")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from hoi_core.cli import jsonout

    from hoi_core.data.export import export_dataset
    from hoi_core.errors import InputError

    if not os.path.isdir(args.dir):
        raise InputError(f"{args.dir}: no such dataset folder")
    s = export_dataset(args.dir, args.format, args.out, overwrite=args.overwrite, limit=args.limit,
                       progress=not args.no_progress)
    if args.json:
        jsonout.emit(args, s)
    else:
        extra = (f"{s['gt_instances']} object instances, {s['models']} models" if s["format"] == "bop"
                 else f"{s['annotations']} annotations ({', '.join(s['splits'])})")
        print(f"{args.out}: {s['format']} export of {s['frames']} frame(s), {s['images']} images, {extra}")
    return 0
