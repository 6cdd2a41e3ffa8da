"""``hoi hand export``: write a posed hand mesh (.glb/.obj/.ply) and a JSON of its parameters."""
from __future__ import annotations

import json
import math
from pathlib import Path

from hoi_core.cli.args import BETA_MAX, beta, non_negative_int
from hoi_core.errors import InputError

POSES = ("flat", "fist", "pinch", "spread", "tripod", "power", "random")
FORMATS = (".glb", ".obj", ".ply")


def register(sub):
    from hoi_core.cli.main import group
    g = group(sub, "hand", "Hand model tools (built-in hand or MANO).")
    p = g.add_parser("export", help="Export a posed hand mesh and its parameters and 21 joints.",
                     description="Export a posed hand mesh (frame h, metres) plus a JSON beside "
                                 "it with the parameters and the 21 joints (manopth order).")
    p.add_argument("--pose", default="flat", choices=POSES, help="preset pose, or random within "
                   "the joint limits (default flat)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed for --pose random (default 0)")
    p.add_argument("--betas", type=beta, nargs="+", metavar="B", default=None,
                   help=f"10 shape parameters in standard deviations, each within ±{BETA_MAX:g} (default zeros)")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--mano", type=Path, default=None,
                   help="use this MANO_RIGHT.pkl/MANO_LEFT.pkl instead of the built-in hand")
    p.add_argument("--out", type=Path, required=True, help="output mesh: .glb, .obj or .ply")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_export)


def _validate(args):
    ext = args.out.suffix.lower()
    if ext not in FORMATS:
        raise InputError(f"--out must end in {', '.join(FORMATS)}, got '{args.out}'")
    betas = [0.0] * 10 if args.betas is None else list(args.betas)
    if len(betas) != 10:
        raise InputError(f"--betas needs exactly 10 values, got {len(betas)}")
    if not all(math.isfinite(b) for b in betas):
        raise InputError(f"--betas must be finite numbers, got {betas}")
    if args.mano is not None and not args.mano.is_file():
        raise InputError(f"--mano: file not found: {args.mano}")
    return ext, betas


def run_export(args):
    ext, betas = _validate(args)
    import numpy as np
    import trimesh

    from hoi_core.hand import limits, numpy_hand, poses
    if args.mano is not None:
        from hoi_core.hand.mano import load_mano_arrays
        arrays = load_mano_arrays(args.mano, side=args.side)
        faces = arrays["faces_closed"]
        model_name = "mano"
    else:
        arrays = numpy_hand.builtin_arrays(args.side)
        faces = arrays["faces"]
        model_name = "builtin"
    if args.pose == "random":
        hand_pose = limits.sample_pose(np.random.default_rng(args.seed), 1, side=args.side)[0]
    else:
        hand_pose = poses.preset(args.pose, args.side)
    v, j = numpy_hand.forward_numpy(arrays, hand_pose=hand_pose, betas=np.asarray(betas))
    out = args.out
    mesh = trimesh.Trimesh(v, faces, process=False)
    meta = {
        "format": "hoi-hand", "version": 1, "model": model_name, "side": args.side,
        "pose": args.pose, "seed": args.seed if args.pose == "random" else None,
        "global_orient": [0.0, 0.0, 0.0], "hand_pose": [float(x) for x in hand_pose],
        "betas": [float(b) for b in betas], "transl": [0.0, 0.0, 0.0], "frame": "h",
        "units": "m", "joints_order": "manopth21",
        "joints": np.round(j, 7).tolist(), "mesh": out.name,
        "vertices": int(len(v)), "faces": int(len(faces)), "watertight": bool(mesh.is_watertight),
    }
    jpath = out.with_suffix(".json")
    from hoi_core import atomic

    # both files are written to temporaries first; the mesh moves into place, then the JSON, and a
    # failure leaves no temporary behind
    with atomic.open_write(jpath, "w", fsync=False) as jf:
        jf.write(json.dumps(meta, indent=1))
        atomic.write_with(out, lambda tmp: mesh.export(tmp, file_type=ext[1:]), fsync=False)
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"mesh": str(out), "params": str(jpath), "model": model_name, "side": args.side,
                        "pose": args.pose, "vertices": int(len(v)), "faces": int(len(faces)),
                        "watertight": meta["watertight"]},
                 f"wrote {out} ({len(v)} vertices, {len(faces)} faces) and {jpath}")
    return 0
