"""Render throughput: seconds per view and per 8-view frame, all ground-truth passes vs RGB alone.

Goal (issue 7): at 256², Cycles 16 spp with denoising, <= 1.0 s per view on 2 CPU cores, and the
ground-truth passes (Depth + Normal + Object Index from the same render, read back and written as
mask.png / depth.exr / normal.exr) adding <= 15 % over rendering RGB alone.

The scene is a representative frame (5k-face hand-like ellipsoid, textured sphere, three boxes,
image-textured table, area + sun light, world) built by render_jobs.build from a SceneSpec.
Modes are interleaved round by round so machine noise hits them alike; medians are reported.

    .venv/bin/python bench/render_throughput.py [--res 256] [--spp 16] [--rounds 3] [--threads 2]
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
_TMP = tempfile.mkdtemp(prefix="hoi-bench-render-")
os.environ.setdefault("BLENDER_USER_RESOURCES", os.path.join(_TMP, "blender_user"))
os.environ.setdefault("XDG_CACHE_HOME", os.path.join(_TMP, "cache"))

from hoi_core.scene import spec as S  # noqa: E402


def make_scene(d: str, res: int, spp: int, views: int) -> dict:
    hv, hf = S.icosphere(1.0, 4, center=(0.08, 0.0, 0.0), scale=(0.09, 0.045, 0.022))
    S.write_mesh_npz(os.path.join(d, "hand.npz"), hv, hf)
    ov, of = S.icosphere(0.035, 3)
    uv = [[0.5 + math.atan2(p[1], p[0]) / (2 * math.pi), 0.5 + math.asin(max(-1.0, min(1.0, p[2] / 0.035))) / math.pi]
          for p in ov]
    S.write_mesh_npz(os.path.join(d, "object.npz"), ov, of, uv=uv)
    dis = []
    for i in range(3):
        bv, bf = S.box((0.05, 0.04 + 0.01 * i, 0.08))
        S.write_mesh_npz(os.path.join(d, f"distractor_{i:02d}.npz"), bv, bf)
        a = 2 * math.pi * i / 3
        dis.append({"category": "box", "id": f"box-{i}", "mesh": f"distractor_{i:02d}.npz",
                    "wTo": S.translation((0.2 * math.cos(a), 0.2 * math.sin(a), 0.04)),
                    "material": S.default_material((0.2, 0.3 + 0.2 * i, 0.7), 0.5,
                                                   {"kind": "noise", "scale": 6.0, "color2": [0.1, 0.1, 0.2]})})
    target = [0.02, 0.0, 0.1]
    cams = []
    for i in range(views):
        a = 2 * math.pi * i / views
        eye = [target[0] + 0.4 * math.cos(a), target[1] + 0.4 * math.sin(a), target[2] + 0.25]
        cams.append({"name": f"cam{i:02d}", "width": res, "height": res, "K": S.intrinsics(res, res, 50.0),
                     "cTw": S.look_at_cTw(eye, target)})
    spec = {
        "version": 1, "id": "bench", "seed": 0,
        "hand": {"model": "builtin", "side": "right", "global_orient": [0.0] * 3, "hand_pose": [0.0] * 45,
                 "betas": [0.0] * 10, "transl": [0.0] * 3, "mesh": "hand.npz",
                 "wTh": S.translation((-0.06, 0.0, 0.13)), "joints_h": [[0.0, 0.0, 0.0]] * 21,
                 "material": S.default_material((0.75, 0.55, 0.45), 0.6)},
        "object": {"category": "ball", "id": "ball", "mesh": "object.npz", "wTo": S.translation((0.02, 0.0, 0.073)),
                   "material": S.default_material((0.8, 0.2, 0.1), 0.4,
                                                  {"kind": "checker", "scale": 8.0, "color2": [0.9, 0.9, 0.9]})},
        "distractors": dis,
        "table": {"wTt": S.translation((0, 0, 0)), "size": [1.2, 1.2],
                  "material": S.default_material((0.6, 0.5, 0.4), 0.8,
                                                 {"kind": "image", "image": "skimage:brick", "scale": 3.0,
                                                  "color2": [0, 0, 0]})},
        "lights": [{"type": "AREA", "wTl": S.translation((0, 0, 1.2)), "energy": 40.0, "color": [1, 1, 1], "size": 0.6},
                   {"type": "SUN", "wTl": S.translation((0, 0, 1)), "energy": 1.5, "color": [1, 0.95, 0.9], "size": 0.1}],
        "world": {"color": [0.3, 0.3, 0.32], "strength": 0.5, "image": None},
        "cameras": cams,
        "render": {"samples": spp, "denoise": True, "seed": 0},
    }
    return S.save(spec, os.path.join(d, "scene.json"))


def run_mode(spec, d, gt: bool, quality: str, threads: int, out: str) -> list[float]:
    """Build the scene, render every view (with its files written); seconds per view."""
    from render_jobs import build, compat, passes, writer

    scene = compat.reset_scene()
    compat.select_device(scene, "cpu")
    built = build.build_scene(spec, d, texture_dirs=[d], gt_passes=gt, threads=threads)
    compat.set_denoise(built["scene"], True, quality, "NONE" if quality == "FAST" else "ACCURATE")
    times = []
    for i, (ob, cam) in enumerate(zip(built["cameras"], spec["cameras"])):
        t0 = time.perf_counter()
        c0 = time.process_time()
        p = passes.render_view(built["scene"], ob, cam, os.path.join(out, f"r{i}.exr"), gt)
        arrays = writer.view_arrays(p, cam) if gt else {"rgb": writer.srgb_encode(p.rgb_linear)}
        writer.write_view(os.path.join(out, f"v{i:02d}"), arrays, cam)
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--cameras", dest="views", type=int, default=8, help="cameras per frame")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--memory-frames", type=int, default=30,
                    help="frames of the memory check (build + 2 views at 64², 1 spp each); 0 skips it")
    ap.add_argument("--skip-high", action="store_true", help="skip the default-quality (HIGH) denoise rows")
    args = ap.parse_args()

    import bpy  # noqa: F401  (import cost outside the timings)

    d = os.path.join(_TMP, "scene")
    os.makedirs(d)
    spec = make_scene(d, args.res, args.spp, args.views)
    from render_jobs.job import ensure_textures
    ensure_textures(spec, d)
    modes = [("RGB only", False, "FAST"), ("RGB + GT passes", True, "FAST")]
    if not args.skip_high:
        modes += [("RGB only, denoise HIGH", False, "HIGH"), ("RGB + GT, denoise HIGH", True, "HIGH")]
    res: dict[str, list[list[float]]] = {m[0]: [] for m in modes}
    run_mode(spec, d, True, "FAST", args.threads, os.path.join(_TMP, "warm"))  # warm-up (kernels, OIDN)
    for r in range(args.rounds):
        for name, gt, q in modes:
            res[name].append(run_mode(spec, d, gt, q, args.threads, os.path.join(_TMP, f"o{r}")))
    print(f"\nrender throughput: {args.res}x{args.res}, Cycles CPU {args.spp} spp + OIDN, {args.views} views, "
          f"{args.threads} threads, {args.rounds} rounds (medians); bpy {bpy.app.version_string}")
    print("wall = elapsed seconds; cpu = process CPU seconds over all threads (robust to other load;\n"
          f"on an idle machine wall ~ cpu / {args.threads}). load average now: {os.getloadavg()[0]:.1f}")
    print(f"{'mode':<26} {'wall s/view':>11} {'wall s/frame':>12} {'cpu s/view':>10} {'vs RGB only (wall/cpu)':>24}")
    base = {}
    for name, gt, q in modes:
        per_view = float(np.median([t[0] for rr in res[name] for t in rr]))
        per_frame = float(np.median([sum(t[0] for t in rr) for rr in res[name]]))
        cpu_view = float(np.median([t[1] for rr in res[name] for t in rr]))
        if not gt:
            base[q] = (per_view, cpu_view)
        rel = (f"{(per_view / base[q][0] - 1) * 100:+.1f} % / {(cpu_view / base[q][1] - 1) * 100:+.1f} %"
               if gt and q in base else "-")
        print(f"{name:<26} {per_view:11.3f} {per_frame:12.2f} {cpu_view:10.3f} {rel:>24}")
    print(f"max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    gt_v = float(np.median([t[0] for rr in res["RGB + GT passes"] for t in rr]))
    ok = gt_v <= 1.0 and gt_v <= 1.15 * base["FAST"][0]
    print(f"goal (<= 1.0 s/view with GT, GT overhead <= 15 %): {'met' if ok else 'NOT met'}")
    if args.memory_frames:
        memory_check(spec, d, args.memory_frames, args.threads)
    return 0


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory_check(spec, d, n: int, threads: int) -> None:
    """Resident memory over many frames in one process (reset to factory settings per frame)."""
    small = dict(spec, cameras=[dict(c, width=64, height=64, K=S.intrinsics(64, 64, 50.0)) for c in spec["cameras"][:2]],
                 render={"samples": 1, "denoise": False, "seed": 0})
    rss = []
    for k in range(n):
        run_mode(small, d, True, "FAST", threads, os.path.join(_TMP, "mem"))
        rss.append(_rss_mb())
    marks = sorted({0, n // 2, n - 1})
    print(f"memory over {n} frames (RSS MB after frame " + ", ".join(f"{m + 1}: {rss[m]:.0f}" for m in marks)
          + f"); growth after frame {marks[0] + 1}: {rss[-1] - rss[0]:+.1f} MB")


if __name__ == "__main__":
    sys.exit(main())
