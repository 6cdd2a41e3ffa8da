"""Grasp synthesis per category: success rate against the issue-4 goals and seconds per grasp.

For each category, ``--objects`` objects (seeds 0..k-1) get ``--n`` grasps each. An object
*succeeds* when its best grasp passes every goal: max penetration <= 2 mm, >= 3 contact regions
within 2 mm, min hand-object distance <= 5 mm, simulation displacement <= 2 cm. The table shows
per category: success rate, and medians over the objects' best grasps of the figures, plus the
median wall time per grasp (synthesis of n grasps / n, including SDF, optimisation, evaluation and
simulation). "user:*" rows are arbitrary meshes (trimesh primitives, one with a hole repaired by
hoi_core.objects.io) to show it is not tuned to the procedural generators.

Baseline (same run, same objects): the initialisation alone (sampled approach + grid-searched
closure, no optimisation), evaluated the same way. It shows what the optimisation adds.

    .venv/bin/python bench/grasp.py [--objects 3] [--n 3] [--categories bottle,mug] [--no-baseline]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from hoi_core.grasp import synthesize_grasps  # noqa: E402
from hoi_core.grasp.quality import GOALS  # noqa: E402
from hoi_core.objects import CATEGORIES, ObjectMesh, sample_object  # noqa: E402


def user_meshes():
    """Arbitrary meshes through the user-mesh path (load + repair)."""
    import tempfile

    import trimesh

    from hoi_core.objects import io

    out = {}
    with tempfile.TemporaryDirectory() as d:
        tor = trimesh.creation.torus(0.035, 0.012, major_sections=48, minor_sections=16)
        cap = trimesh.creation.capsule(height=0.12, radius=0.022, count=[24, 24])
        cup = trimesh.creation.cylinder(radius=0.035, height=0.11, sections=48)
        cup = trimesh.Trimesh(cup.vertices, cup.faces[cup.face_normals[:, 2] < 0.5], process=False)  # no lid: open
        cup.apply_scale(1000.0)  # a millimetre file
        for name, m, units in (("torus", tor, "m"), ("capsule", cap, "m"), ("open_cylinder_mm", cup, "mm")):
            p = Path(d) / f"{name}.stl"
            m.export(p)
            out[f"user:{name}"] = io.load_mesh(p, units=units, center="ground")
    return out


def run_one(obj: ObjectMesh, n: int, seed: int, baseline: bool, shell: bool = False):
    t = time.perf_counter()
    kw = dict(iters=0) if baseline else {}
    gs = synthesize_grasps(obj, n=n, rng=seed, **kw)
    dt = (time.perf_counter() - t) / n
    q = dict(gs[0].quality)
    if shell:  # the best grasp re-simulated with the hand as one concave shell (the old protocol)
        from hoi_core.grasp import quality as Q
        from hoi_core.hand import HandModel

        hf = HandModel.builtin(gs[0].side).faces_closed
        q["sim_shell_cm"] = Q.simulation_displacement(Q.SimObject(obj.vertices, obj.faces),
                                                      gs[0].vertices.astype(np.float64), hf) * 100.0
    return q, dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--n", type=int, default=3)
    ap.add_argument("--categories", default="all")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-user", action="store_true", help="skip the user:* meshes")
    ap.add_argument("--user", action="store_true", help="add the user:* meshes to --categories")
    ap.add_argument("--shell", action="store_true",
                    help="also re-simulate each best grasp with the hand as one concave shell (old protocol)")
    args = ap.parse_args(argv)
    cats = list(CATEGORIES) if args.categories == "all" else [c for c in args.categories.split(",") if c]
    rows = []
    objs: list[tuple[str, list]] = [(c, [sample_object(c, np.random.default_rng([s, 17])) for s in range(args.objects)])
                                    for c in cats]
    if not args.no_user and (args.categories == "all" or args.user):
        objs += [(k, [v]) for k, v in user_meshes().items()]
    import os

    load0 = os.getloadavg()
    all_ok, all_ok_b, all_t = [], [], []
    for cat, lst in objs:
        res, res_b = [], []
        for i, o in enumerate(lst):
            res.append(run_one(o, args.n, i, False, shell=args.shell))
            if not args.no_baseline:
                res_b.append(run_one(o, args.n, i, True))
            print(f"  {cat} #{i}: pass={res[-1][0]['passes_goals']} "
                  f"pen={res[-1][0]['max_penetration_mm']:.2f}mm reg={res[-1][0]['n_contact_regions']} "
                  f"sim={res[-1][0].get('sim_displacement_cm', float('nan')):.2f}cm {res[-1][1]:.1f}s/grasp",
                  file=sys.stderr, flush=True)
        qs = [q for q, _ in res]
        ok = [q["passes_goals"] for q in qs]
        all_ok += ok
        all_t += [t for _, t in res]
        row = {
            "category": cat, "objects": len(lst), "success": np.mean(ok) * 100,
            "pen": statistics.median(q["max_penetration_mm"] for q in qs),
            "vol": statistics.median(q["intersection_volume_cm3"] for q in qs),
            "reg": statistics.median(q["n_contact_regions"] for q in qs),
            "dist": statistics.median(q["min_distance_mm"] for q in qs),
            "sim": statistics.median(q.get("sim_displacement_cm", float("nan")) for q in qs),
            "t": statistics.median(t for _, t in res),
        }
        if args.shell:
            row["shell"] = statistics.median(q["sim_shell_cm"] for q in qs)
        if res_b:
            okb = [q["passes_goals"] for q, _ in res_b]
            all_ok_b += okb
            row["success_b"] = np.mean(okb) * 100
            row["sim_b"] = statistics.median(q.get("sim_displacement_cm", float("nan")) for q, _ in res_b)
        rows.append(row)
    print(f"goals: max penetration <= {GOALS['max_penetration_mm']} mm, contact regions >= "
          f"{GOALS['n_contact_regions']}, min distance <= {GOALS['min_distance_mm']} mm, "
          f"sim displacement <= {GOALS['sim_displacement_cm']} cm; {args.n} grasps per object, best one scored")
    hdr = (f"{'category':<22}{'obj':>4}{'success%':>9}{'pen mm':>8}{'vol cm3':>8}{'regions':>8}"
           f"{'dist mm':>8}{'sim cm':>8}{'s/grasp':>8}")
    if args.shell:
        hdr += f"{'shell cm':>9}"
    if not args.no_baseline:
        hdr += f"{'| init-only success%':>21}{'sim cm':>8}"
    print(hdr)
    for r in rows:
        line = (f"{r['category']:<22}{r['objects']:>4}{r['success']:>9.0f}{r['pen']:>8.2f}{r['vol']:>8.2f}"
                f"{r['reg']:>8.1f}{r['dist']:>8.2f}{r['sim']:>8.2f}{r['t']:>8.1f}")
        if "shell" in r:
            line += f"{r['shell']:>9.2f}"
        if "success_b" in r:
            line += f"{r['success_b']:>21.0f}{r['sim_b']:>8.2f}"
        print(line)
    tail = f"{'all':<22}{len(all_ok):>4}{np.mean(all_ok) * 100:>9.0f}{'':>48}{statistics.median(all_t):>8.1f}"
    if args.shell:
        tail += f"{'':>9}"
    if all_ok_b:
        tail += f"{np.mean(all_ok_b) * 100:>21.0f}"
    print(tail)
    load1 = os.getloadavg()
    print(f"load average (1/5/15 min) at start {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end "
          f"{load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on {os.cpu_count()} CPUs; torch threads 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
