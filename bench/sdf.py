"""Bench: truncated SDF on the hand-frame grid — ours vs point-cloud-utils vs libigl (one run).

Same mesh (a 20,480-face icosphere, r = 0.1 m, in the 0.32 m hand grid) and same grids for all
three. Columns: median wall time (s), speed-up of ours over the faster baseline, max |error| in the
band in voxels (ours vs exact point-to-triangle distance from libigl's AABB
point_mesh_squared_distance, on voxels with exact distance < trunc - 0.25 voxel), and sign
mismatches of ours against point-cloud-utils (voxels with |d| > 1e-6 m).

    .venv/bin/python bench/sdf.py [--res 32 64 128] [--repeats 3] [--faces-subdiv 5]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _median_time(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--subdiv", type=int, default=5, help="icosphere subdivisions (5 -> 20,480 faces)")
    ap.add_argument("--trunc", type=float, default=0.02)
    args = ap.parse_args(argv)

    import igl
    import point_cloud_utils as pcu
    import trimesh

    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.sdf import mesh_to_tsdf

    m = trimesh.creation.icosphere(subdivisions=args.subdiv, radius=0.1)
    m.apply_translation([0.06, 0.0, -0.03])
    V = np.ascontiguousarray(m.vertices, dtype=np.float64)
    F = np.ascontiguousarray(m.faces, dtype=np.int64)
    print(f"mesh: icosphere, {len(F)} faces, watertight={m.is_watertight}; trunc {args.trunc} m; "
          f"median of {args.repeats} runs")
    rows = []
    for R in args.res:
        g = hand_grid(R)
        P = g.points(flat=True)
        t_ours, ours = _median_time(lambda: mesh_to_tsdf(V, F, g, args.trunc), args.repeats)
        t_pcu, (d_pcu, _, _) = _median_time(lambda: pcu.signed_distance_to_mesh(P, V, F), args.repeats)
        t_igl, _ = _median_time(lambda: igl.signed_distance(P, V, F), args.repeats)
        d2, _, _ = igl.point_mesh_squared_distance(P, V, F)
        ex = np.sqrt(d2)
        o = ours.reshape(-1).astype(np.float64)
        inb = ex < args.trunc - 0.25 * g.voxel
        err = float(np.max(np.abs(np.abs(o[inb]) - ex[inb])) / g.voxel) if inb.any() else 0.0
        outside_ok = bool(np.all(np.abs(o[ex >= args.trunc]) == np.float32(args.trunc)))
        sure = np.abs(d_pcu) > 1e-6
        mism = int(np.sum((o[sure] < 0) != (d_pcu[sure] < 0)))
        best = min(t_pcu, t_igl)
        rows.append((R, t_ours, t_pcu, t_igl, best / t_ours, err, mism, int(sure.sum()), outside_ok))
        print(f"  done {R}: ours {t_ours:.3f}s pcu {t_pcu:.3f}s igl {t_igl:.3f}s", flush=True)
    print()
    print("| res | ours (s) | pcu (s) | libigl (s) | speed-up vs faster | max band err (voxel) | "
          "sign mismatches vs pcu | clipped outside band |")
    print("|---|---|---|---|---|---|---|---|")
    for R, a, b, c, sp, err, mism, n, ok in rows:
        print(f"| {R}³ | {a:.3f} | {b:.3f} | {c:.3f} | {sp:.1f}x | {err:.4f} | {mism} / {n} | {ok} |")


if __name__ == "__main__":
    main()
