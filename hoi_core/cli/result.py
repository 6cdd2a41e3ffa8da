"""``hoi result ...``: result folders (docs/result-format.md).

- ``hoi result from-frame FRAME_DIR --out RESULT_DIR``: a rendered frame's ground truth as a result,
  so a dataset can be inspected in Blender (File > Import > Hand-Object Result) before any model exists.
- ``hoi result check RESULT_DIR``: validate a result folder.
- ``hoi result texture RESULT_DIR [--out DIR] [--size 1024]``: UV-unwrap the hand and object and bake
  colour textures from the result's view images (docs/texture.md).
- ``hoi result export RESULT_DIR --out FILE.glb``: the hand and object as a glTF binary (world
  frame, PBR materials with the textures when the result has them), for any 3D tool.
"""
from __future__ import annotations

from hoi_core.cli import jsonout
from hoi_core.cli.main import group


def register(sub) -> None:
    g = group(sub, "result", "result folders: export a frame's ground truth, validate")
    p = g.add_parser("from-frame", help="export a rendered frame's ground truth as a result folder")
    p.add_argument("frame_dir", metavar="FRAME_DIR", help="a frame folder, e.g. DIR/frames/000000")
    p.add_argument("--out", required=True, metavar="RESULT_DIR", help="result folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace RESULT_DIR if it is not empty")
    jsonout.add(p)
    p.set_defaults(func=from_frame)
    p = g.add_parser("check", help="validate a result folder")
    p.add_argument("result_dir", metavar="RESULT_DIR")
    jsonout.add(p)
    p.set_defaults(func=check)
    p = g.add_parser("texture", help="bake colour textures for the hand and object from the result's views",
                     description="UV-unwrap the hand and object (xatlas) and bake a colour texture for each from "
                                 "the result's view images, with visibility against both meshes (docs/texture.md).")
    p.add_argument("result_dir", metavar="RESULT_DIR")
    p.add_argument("--out", default=None, metavar="DIR", help="write here (default: replace RESULT_DIR in place)")
    p.add_argument("--size", type=int, default=1024, help="texture size in texels (default 1024)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is not empty")
    jsonout.add(p)
    p.set_defaults(func=texture)
    p = g.add_parser("export", help="export the hand and object as a textured glTF binary (.glb)",
                     description="Write the result's hand and object, in the world frame, as one glTF 2.0 binary "
                                 "with a PBR material per part (its baked texture, else its material colour).")
    p.add_argument("result_dir", metavar="RESULT_DIR")
    p.add_argument("--out", required=True, metavar="FILE", help="the .glb file to write")
    p.add_argument("--format", default="glb", choices=["glb"], help="file format (glb)")
    p.add_argument("--frame", default="world", choices=["world", "hand"], help="coordinates (default world)")
    jsonout.add(p)
    p.set_defaults(func=export)


def from_frame(args) -> int:
    from hoi_core import result

    r = result.from_frame(args.frame_dir)
    out = result.write_result(r, args.out, overwrite=args.overwrite)
    nh, no = len(r.hand.vertices), len(r.object.vertices)
    jsonout.emit(args, {"out": str(out), "id": r.id, "hand_vertices": nh, "object_vertices": no, "views": len(r.views)},
                 f"wrote {out} (frame {r.id}: hand {nh} vertices, object {no} vertices, {len(r.views)} views)")
    return 0


def check(args) -> int:
    from hoi_core import result

    r = result.read_result(args.result_dir)
    parts = [p for p in ("hand", "object") if getattr(r, p) is not None]
    jsonout.emit(args, {"result_dir": args.result_dir, "valid": True, "id": r.id, "parts": parts,
                        "views": len(r.views), "per_view": len(r.per_view)},
                 f"ok: {args.result_dir} (id {r.id}; {', '.join(parts)}; {len(r.views)} views; "
                 f"{len(r.per_view)} per-view reconstructions)")
    return 0


def texture(args) -> int:
    from pathlib import Path

    from hoi_core import result
    from hoi_core.texture.atlas import check_size
    from hoi_core.texture.bake import texture_result

    check_size(args.size, "--size")
    r = result.read_result(args.result_dir)
    out, stats, t = texture_result(r, size=args.size)
    dest = Path(args.out) if args.out else Path(args.result_dir)
    result.write_result(out, dest, overwrite=args.overwrite or args.out is None)
    seen = ", ".join(f"{p} {s.seen_fraction:.0%} of texels seen" for p, s in stats.items())
    jsonout.emit(args, {"out": str(dest), "size": args.size,
                        "seen_fraction": {p: s.seen_fraction for p, s in stats.items()},
                        "unwrap_s": t["unwrap_s"], "bake_s": t["bake_s"]},
                 f"wrote {dest}: {args.size}² textures ({seen}); unwrap {t['unwrap_s']:.2f} s, bake {t['bake_s']:.2f} s")
    return 0


def export(args) -> int:
    from hoi_core import result
    from hoi_core.texture.export import write_glb

    r = result.read_result(args.result_dir)
    n = write_glb(r, args.out, frame=args.frame)
    jsonout.emit(args, {"out": str(args.out), "meshes": n, "frame": args.frame},
                 f"wrote {args.out} ({n} meshes, {args.frame} frame)")
    return 0
