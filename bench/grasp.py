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

``--methods optimise,ghop`` runs both initialisation families of ``hoi grasp`` on the same objects and
seeds (``ghop``: score distillation with the G-HOP prior, docs/ghop.md) and adds a second table with the
columns of the G-HOP thesis's Table 7.2, over *every* grasp (not only the best): maxD (largest depth of a hand
vertex inside the object, cm), avgD (mean depth over the inside vertices, cm), vol (hand ∩ object, cm³), disp
(simulated object displacement, cm), contact ratio (share of grasps touching the object), plus success rate of
the best grasp, s/grasp and diversity (the standard deviation of each hand vertex over an object's grasps in the
object frame, averaged over vertices and objects, cm; thesis Fig. 7.12). Object poses: each mesh as generated
(resting on its base, z up), gravity along −z in the simulation; grasps per object: ``--n``.

    .venv/bin/python bench/grasp.py [--objects 3] [--n 3] [--categories bottle,mug] [--no-baseline]
    .venv/bin/python bench/grasp.py --methods optimise,ghop --objects 1 --n 3 --no-baseline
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


def run_one(obj: ObjectMesh, n: int, seed: int, baseline: bool, shell: bool = False, method: str = "optimise",
            prior=None):
    t = time.perf_counter()
    kw = dict(iters=0) if baseline else {}
    if method == "ghop":
        from hoi_core.prior.grasp import synthesize_ghop
        cat = obj.category if obj.category in CATEGORIES else None
        gs, _ = synthesize_ghop(obj, cat, n=n, rng=seed, checkpoint=prior)
    else:
        gs = synthesize_grasps(obj, n=n, rng=seed, **kw)
    dt = (time.perf_counter() - t) / n
    q = dict(gs[0].quality)
    q["_all"] = [dict(g.quality) for g in gs]
    q["_vertices"] = np.stack([g.vertices for g in gs]).astype(np.float64)
    if shell:  # the best grasp re-simulated with the hand as one concave shell (the old protocol)
        from hoi_core.grasp import quality as Q
        from hoi_core.hand import HandModel

        hf = HandModel.builtin(gs[0].side).faces_closed
        q["sim_shell_cm"] = Q.simulation_displacement(Q.SimObject(obj.vertices, obj.faces),
                                                      gs[0].vertices.astype(np.float64), hf) * 100.0
    return q, dt


def table_72(results: dict) -> None:
    """The thesis's Table 7.2 columns per method over every grasp of every object (means), with success of
    the best grasp, s/grasp and diversity."""
    from hoi_core.prior.sample import hand_vertex_std_cm

    print("\nG-HOP Table 7.2 columns, every grasp of every object (means; G-HOP on ObMan: maxD 0.74, avgD 0.51, "
          "vol 17.40, disp 1.85, ratio 0.93)")
    print(f"{'method':<10}{'objects':>8}{'grasps':>7}{'maxD cm':>8}{'avgD cm':>8}{'vol cm3':>8}{'disp cm':>8}"
          f"{'ratio':>6}{'success%':>9}{'s/grasp':>8}{'div cm':>7}")
    for m, res in results.items():
        allq = [g for q, _ in res for g in q["_all"]]
        disp = [g["sim_displacement_cm"] for g in allq if "sim_displacement_cm" in g]
        print(f"{m:<10}{len(res):>8}{len(allq):>7}"
              f"{np.mean([g['max_penetration_mm'] / 10 for g in allq]):>8.3f}"
              f"{np.mean([g['mean_penetration_mm'] / 10 for g in allq]):>8.3f}"
              f"{np.mean([g['intersection_volume_cm3'] for g in allq]):>8.2f}"
              f"{(np.mean(disp) if disp else float('nan')):>8.2f}"
              f"{np.mean([g['n_contact_regions'] > 0 for g in allq]):>6.2f}"
              f"{np.mean([q['passes_goals'] for q, _ in res]) * 100:>9.0f}"
              f"{statistics.median(t for _, t in res):>8.1f}"
              f"{np.mean([hand_vertex_std_cm(q['_vertices']) for q, _ in res]):>7.2f}")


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
    ap.add_argument("--methods", default="optimise", help="comma-separated: optimise, ghop (same objects and seeds)")
    ap.add_argument("--prior", help="G-HOP checkpoint for --methods ...ghop (default: the shipped one)")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    if not set(methods) <= {"optimise", "ghop"} or not methods:
        ap.error(f"--methods {args.methods!r}: choose from optimise, ghop")
    if methods != ["optimise"]:
        return compare_methods(args, methods)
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


def compare_methods(args, methods) -> int:
    """Every method on the same objects and seeds: the per-category table of each, then Table 7.2."""
    import os

    cats = list(CATEGORIES) if args.categories == "all" else [c for c in args.categories.split(",") if c]
    objs = [(c, sample_object(c, np.random.default_rng([s, 17]))) for c in cats for s in range(args.objects)]
    if not args.no_user and (args.categories == "all" or args.user):
        objs += list(user_meshes().items())
    load0 = os.getloadavg()
    results = {m: [] for m in methods}
    for i, (cat, o) in enumerate(objs):
        for m in methods:
            q, t = run_one(o, args.n, i, False, method=m, prior=args.prior)
            results[m].append((q, t))
            print(f"  {m:<9} {cat:<20} pass={q['passes_goals']} pen={q['max_penetration_mm']:.2f}mm "
                  f"reg={q['n_contact_regions']} sim={q.get('sim_displacement_cm', float('nan')):.2f}cm {t:.1f}s/grasp",
                  file=sys.stderr, flush=True)
    print(f"{len(objs)} objects ({args.objects} per category{', + user meshes' if len(objs) > len(cats) * args.objects else ''}), "
          f"{args.n} grasps per object, object as generated (z up, resting on its base), gravity -z")
    print(f"{'object':<24}" + "".join(f"{m + ' pass':>14}{'pen mm':>8}{'vol cm3':>8}{'sim cm':>8}" for m in methods))
    for i, (cat, _) in enumerate(objs):
        line = f"{cat:<24}"
        for m in methods:
            q = results[m][i][0]
            line += (f"{str(q['passes_goals']):>14}{q['max_penetration_mm']:>8.2f}{q['intersection_volume_cm3']:>8.2f}"
                     f"{q.get('sim_displacement_cm', float('nan')):>8.2f}")
        print(line)
    table_72(results)
    load1 = os.getloadavg()
    print(f"load average (1/5/15 min) at start {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end "
          f"{load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on {os.cpu_count()} CPUs; torch threads 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
