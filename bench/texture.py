"""Bench: texture unwrapping and baking (issue 18 goal: ≤ 3 s for unwrapping and baking both meshes at
1024² on 2 CPU cores) and the bake's z-buffer visibility beside ray casting with trimesh + Embree.

Per frame of a rendered dataset, two geometry sources, the 8 views' rgb.png as input:

* ``gt``: the frame's ground-truth hand and object (``hoi result from-frame``);
* ``image-only``: ``hoi reconstruct`` on the images and cameras alone (its hand is the fitted model, its
  object the marching-cubes surface of the resolver's TSDF, many more faces and charts than a GT mesh).

Timed (medians over ``--repeats``): xatlas unwrapping of both meshes and the bake (z-buffers, texel
surface points, visibility, sampling, robust blend, push-pull fill, sRGB encoding) — what
``hoi reconstruct --texture`` adds; loading the images is listed apart.

Visibility baseline: for every texel point of the object and every view, our test (facing, inside the
image, z-buffer of both meshes no nearer than the slack) beside trimesh's ray caster on Embree
(``trimesh.ray.ray_pyembree``; a point is visible when the first hit on the ray from the camera to the
point, over both meshes, is within the same slack of the point's distance) — agreement and time.

    .venv/bin/python bench/texture.py data/estimate_test_categories_clean [--frames 3] [--repeats 3]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

GOAL_S = 3.0


def _med(xs):
    return statistics.median(xs) if xs else float("nan")


def time_texture(result, size, repeats):
    from hoi_core.texture.bake import texture_result

    ts = [texture_result(result, size=size)[2] for _ in range(repeats)]
    return {k: _med([t[k] for t in ts]) for k in ("load_s", "unwrap_s", "bake_s")}


def visibility_vs_embree(result, size: int = 1024, cos_min: float = 0.2, tol: float = 0.002):
    """Our per-texel visibility of the object beside Embree ray casting: (agree, ours_s, embree_s, n)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from hoi_core.data.raster import zbuffer
    from hoi_core.texture.atlas import unwrap
    from hoi_core.texture.bake import BakeView, load_image, texel_surface, visible

    parts = {p: getattr(result, p).transformed(result.wTh) for p in ("hand", "object")}
    obj = unwrap(result.object, size).transformed(result.wTh)
    pix, P, N = texel_surface(obj, size)
    views = [BakeView(v.K, v.cTw, load_image(v.image)) for v in result.views]
    allv = np.concatenate([parts["hand"].vertices, parts["object"].vertices]).astype(np.float64)
    nh = len(parts["hand"].vertices)
    allf = np.concatenate([parts["hand"].faces, parts["object"].faces + nh]).astype(np.int64)
    owner = np.r_[np.zeros(len(parts["hand"].faces), int), np.ones(len(parts["object"].faces), int)]

    t0 = time.perf_counter()
    ours = []
    for bv in views:
        H, W = bv.image.shape[:2]
        depth, tri = zbuffer(allv, allf, bv.K, bv.cTw, W, H)
        own = np.where(tri >= 0, owner[np.maximum(tri, 0)], -1)
        idx = visible(P, N, bv, depth, own == 1, cos_min=cos_min, tol=tol)[0]
        m = np.zeros(len(P), bool)
        m[idx] = True
        ours.append(m)
    t_ours = time.perf_counter() - t0

    t0 = time.perf_counter()
    scene = trimesh.Trimesh(allv, allf, process=False)
    rays = RayMeshIntersector(scene)
    theirs = []
    for bv in views:
        H, W = bv.image.shape[:2]
        R, t = bv.cTw[:3, :3], bv.cTw[:3, 3]
        cam = -R.T @ t
        d = P.astype(np.float64) - cam
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        cos = -np.einsum("ij,ij->i", N.astype(np.float64), d)
        pc = P.astype(np.float64) @ R.T + t
        z = np.maximum(pc[:, 2], 1e-9)
        u = bv.K[0, 0] * pc[:, 0] / z + bv.K[0, 2]
        v = bv.K[1, 1] * pc[:, 1] / z + bv.K[1, 2]
        cand = (cos >= cos_min) & (pc[:, 2] > 1e-4) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        ids = np.nonzero(cand)[0]
        m = np.zeros(len(P), bool)
        if len(ids):
            loc, ray_i, _ = rays.intersects_location(np.repeat(cam[None], len(ids), 0), d[ids], multiple_hits=False)
            first = np.full(len(ids), np.inf)
            np.minimum.at(first, ray_i, np.linalg.norm(loc - cam, axis=1))
            c = np.clip(cos[ids], 1e-3, 1)
            slack = tol + 1.5 * (z[ids] / bv.K[0, 0]) * np.sqrt(1 - c * c) / c
            m[ids] = first >= dist[ids] - slack * dist[ids] / z[ids]
        theirs.append(m)
    t_embree = time.perf_counter() - t0
    ours, theirs = np.stack(ours), np.stack(theirs)
    return float((ours == theirs).mean()), float((ours & ~theirs).sum() / max(ours.sum(), 1)), \
        float((~ours & theirs).sum() / max(theirs.sum(), 1)), t_ours, t_embree, len(P) * len(views)


def main(argv=None):
    import torch

    from hoi_core.infer.image_only import reconstruct_image_only
    from hoi_core.result import from_frame

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    frames = sorted(p for p in (args.dataset / "frames").iterdir() if (p / "scene.json").is_file())[: args.frames]
    if not frames:
        raise SystemExit(f"no frames under {args.dataset / 'frames'}")
    rows, vis = [], []
    for fr in frames:
        for src in ("gt", "image-only"):
            r = from_frame(fr) if src == "gt" else reconstruct_image_only(fr)[0]
            t = time_texture(r, args.size, args.repeats)
            nf = lambda m: len(m.faces) if m is not None else "none"
            rows.append((fr.name, src, nf(r.hand), nf(r.object), t))
            print(f"  {fr.name} {src}: unwrap {t['unwrap_s']:.2f} s, bake {t['bake_s']:.2f} s", flush=True)
        vis.append((fr.name,) + visibility_vs_embree(from_frame(fr), args.size))

    print(f"\n### Unwrap + bake, both meshes, {args.size}², 8 views of 256², "
          f"{torch.get_num_threads()} threads, medians of {args.repeats}\n")
    print("| frame | geometry | hand faces | object faces | load s | unwrap s | bake s | unwrap+bake s | goal ≤ 3 s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, src, fh, fo, t in rows:
        tot = t["unwrap_s"] + t["bake_s"]
        print(f"| {name} | {src} | {fh} | {fo} | {t['load_s']:.2f} | {t['unwrap_s']:.2f} | {t['bake_s']:.2f} | "
              f"{tot:.2f} | {'met' if tot <= GOAL_S else 'missed'} |")
    for src in ("gt", "image-only"):
        # frames where this geometry has both parts (an image-only object can be missing)
        tot = [t["unwrap_s"] + t["bake_s"] for _, s, fh, fo, t in rows if s == src and "none" not in (fh, fo)]
        print(f"| median, both parts | {src} | | | | | | {_med(tot):.2f} | {'met' if _med(tot) <= GOAL_S else 'missed'} |")

    print("\n### Object texel visibility: z-buffer (ours) vs Embree ray casting (trimesh), GT geometry, 8 views\n")
    print("| frame | texel·views | agreement | ours only | Embree only | ours s | Embree s | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for name, agree, o_only, e_only, to, te, n in vis:
        print(f"| {name} | {n} | {agree:.2%} | {o_only:.2%} | {e_only:.2%} | {to:.2f} | {te:.2f} | {te / to:.1f}× |")


if __name__ == "__main__":
    main()
