"""Bench: baked texture quality by leave-one-view-out, beside a flat-colour baseline.

For every frame of a rendered dataset and every held-out view h of that frame (``--heldout``):

1. geometry: (a) the frame's ground-truth meshes (``hoi_core.result.from_frame``), baked with the
   ground-truth instance masks of the 7 bake views as segmentation; (b) the image-only
   reconstruction (``reconstruct_image_only``) from the 7 other views only, baked with that route's
   own segmenter masks (argmax) — no annotation of any view is used for (b);
2. bake: ``hoi_core.texture.bake.texture_result`` from the 7 other views at ``--size``;
3. render: the textured meshes into camera h with ``python -m render_jobs.texture_view`` (a child
   process: Blender, Cycles CPU, Emission = texture, Standard view transform, box filter, 16 spp,
   the renderer's own OpenCV → Blender camera conversion), and the same meshes in one flat colour
   per part: the mean sRGB colour of the part's pixels (ground-truth instance mask) over the 7
   bake views — the single colour with the least squared sRGB error on those views (an oracle
   baseline: it uses the ground-truth masks for (b) too);
4. score, per part (hand: instance 1, object: instance 2), on the pixels of view h where the
   ground-truth instance mask is set AND the render covers them (alpha ≥ 0.5, any part):
   PSNR (sRGB in 0..1) and SSIM (``skimage.metrics.structural_similarity``, data range 1,
   7×7 window, on the bounding box of those pixels plus 3 px; the render is pasted onto the real
   image inside the pixels, so the SSIM map differs only there; score = the mean of the SSIM map,
   averaged over channels, over those pixels). ``cover`` = those pixels / the part's mask pixels.

Texture vs input pixels (the issue's goal: median error ≤ 0.1 in sRGB 0..1): the textured
ground-truth meshes are also rendered into each of their 7 BAKE views and compared with the input
image on the pixels where the ground-truth instance mask (eroded by 1 px) and the render's own part
id agree and the render fully covers the pixel; error = max over R, G, B of |render − input|,
pooled over all those pixels (the mean over channels is printed beside it).

    .venv/bin/python bench/texture_quality.py data/estimate_test_categories_clean \\
        [--frames 12] [--size 512] [--heldout 2] [--recon-frames 12] [--recon-heldout 2] \\
        [--out /tmp/texq]

``--heldout K``: K held-out views per frame, view (3f + j·8/K) mod 8 for frame index f (so the
held-out views rotate over the frames); ``--heldout all`` holds out every view in turn.
``--recon-frames``/``--recon-heldout`` limit the (slower, ~20 s per run) image-only geometry to the
first frames / held-out views. Everything is written under ``--out`` (results.json, table.md,
vis/ side-by-side PNGs: real | texture | flat); nothing is meant to be committed.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

PARTS = {"hand": 1, "object": 2}      # hoi_core.data.format.INSTANCE_HAND / INSTANCE_OBJECT
SSIM_PAD = 3


# ----------------------------------------------------------------------------------------- input
def read_png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im)


def frame_ids(root: Path) -> list[str]:
    """Complete frames (index.jsonl), in id order."""
    idx = root / "index.jsonl"
    if not idx.is_file():
        raise SystemExit(f"{idx}: missing (is {root} a rendered dataset?)")
    from hoi_core.data import format as fmt

    return sorted(e["id"] for e in fmt.read_index(idx))   # bad lines skipped with a warning


def heldout_views(f_index: int, n_views: int, spec: str) -> list[int]:
    if spec == "all":
        return list(range(n_views))
    k = int(spec)
    return sorted({(3 * f_index + j * n_views // k) % n_views for j in range(k)})


def camera_dict(v) -> dict:
    return {"name": v.name, "K": np.asarray(v.K).tolist(), "cTw": np.asarray(v.cTw).tolist(),
            "width": int(v.width), "height": int(v.height)}


# ----------------------------------------------------------------------------------------- render
def render_texture_views(result_dir, cameras: list[dict], out_dir, flat: dict | None, modes=("texture", "flat"),
                         samples: int = 16) -> dict:
    """``render_jobs.texture_view`` in a child process (bpy import and scene state stay there)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = out_dir / "cameras.json"
    cams.write_text(json.dumps(cameras))
    cmd = [sys.executable, "-m", "render_jobs.texture_view", str(result_dir), "--out", str(out_dir),
           "--cameras", str(cams), "--modes", ",".join(modes), "--samples", str(samples)]
    for p, c in (flat or {}).items():
        cmd += ["--flat", f"{p}=" + ",".join(f"{x:.6f}" for x in c)]
    env = dict(os.environ)
    env.setdefault("BLENDER_USER_RESOURCES", str(REPO / ".tmp" / "blender_user"))
    env.setdefault("XDG_CACHE_HOME", str(REPO / ".tmp" / "cache"))
    p = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"render_jobs.texture_view failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return json.loads((out_dir / "renders.json").read_text())


def load_render(out_dir: Path, doc: dict, name: str, mode: str):
    f = doc["files"][name]
    rgba = read_png(out_dir / f[mode]).astype(np.float32) / 255.0
    return rgba[..., :3], read_png(out_dir / f["alpha"]) / 255.0, read_png(out_dir / f["part"])


# ----------------------------------------------------------------------------------------- metrics
def psnr(a: np.ndarray, b: np.ndarray, sel: np.ndarray) -> float:
    mse = float(np.mean((a[sel] - b[sel]) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def masked_ssim(real: np.ndarray, rend: np.ndarray, sel: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    ys, xs = np.nonzero(sel)
    H, W = sel.shape
    y0, y1 = max(ys.min() - SSIM_PAD, 0), min(ys.max() + SSIM_PAD + 1, H)
    x0, x1 = max(xs.min() - SSIM_PAD, 0), min(xs.max() + SSIM_PAD + 1, W)
    if min(y1 - y0, x1 - x0) < 7:
        return float("nan")
    a = real[y0:y1, x0:x1]
    b = np.where(sel[..., None], rend, real)[y0:y1, x0:x1]
    _, S = structural_similarity(a, b, channel_axis=2, data_range=1.0, win_size=7, full=True)
    return float(S.mean(2)[sel[y0:y1, x0:x1]].mean())


def score(real, inst, rend, alpha, part_id: int) -> dict | None:
    gt = inst == part_id
    sel = gt & (alpha >= 0.5)
    if sel.sum() < 20:
        return None
    return {"psnr": psnr(real, rend, sel), "ssim": masked_ssim(real, rend, sel), "pixels": int(sel.sum()),
            "cover": float(sel.sum() / max(gt.sum(), 1))}


def input_pixel_errors(real, inst, rend, alpha, part, part_id: int):
    from scipy import ndimage

    sel = ndimage.binary_erosion(inst == part_id) & (part == part_id) & (alpha >= 0.999)
    d = np.abs(rend[sel] - real[sel])
    return d.max(1), d.mean(1)


# ----------------------------------------------------------------------------------------- one frame
def flat_colours(views, images, insts) -> dict:
    """Per part, the mean sRGB colour over its ground-truth pixels in ``views``."""
    out = {}
    for p, pid in PARTS.items():
        px = np.concatenate([images[v][insts[v] == pid] for v in views])
        if len(px):
            out[p] = np.clip(px.mean(0), 0, 1).tolist()
    return out


def save_vis(path: Path, real, tex, flat, alpha):
    from PIL import Image

    bg = np.full_like(real, 0.15)
    row = [real] + [np.where(alpha[..., None] >= 0.5, x, bg) for x in (tex, flat)]
    Image.fromarray(np.rint(np.concatenate(row, 1) * 255).astype(np.uint8)).save(path)


def run_frame(fdir: Path, f_index: int, args, est, out: Path, rows: list, inpix: dict, log):
    from hoi_core.infer.image_only import reconstruct_image_only
    from hoi_core.result import from_frame, write_result
    from hoi_core.texture.bake import texture_result

    gt = from_frame(fdir)
    names = [v.name for v in gt.views]
    images = {v.name: read_png(v.image)[..., :3].astype(np.float32) / 255.0 for v in gt.views}
    insts = {n: read_png(fdir / "views" / n / "instance.png") for n in names}
    held = heldout_views(f_index, len(names), args.heldout)
    do_recon = f_index < args.recon_frames
    for hk, h in enumerate(held):
        hname = names[h]
        bake_names = [n for n in names if n != hname]
        flat = flat_colours(bake_names, images, insts)
        sources = [("gt", None)]
        if do_recon and hk < args.recon_heldout:
            sources.append(("image-only", None))
        for geom, _ in sources:
            t0 = time.perf_counter()
            if geom == "gt":
                r = copy.copy(gt)
                r.views = [v for v in gt.views if v.name != hname]
                masks = {n: {p: insts[n] == pid for p, pid in PARTS.items()} for n in bake_names}
            else:
                try:
                    r, det = reconstruct_image_only(fdir, views=",".join(str(names.index(n)) for n in bake_names),
                                                    est=est)
                except Exception as e:   # counted and reported, never dropped silently
                    log["failures"].append({"frame": fdir.name, "heldout": hname, "stage": "image-only",
                                            "error": f"{type(e).__name__}: {e}"})
                    continue
                if r.object is None:
                    log["failures"].append({"frame": fdir.name, "heldout": hname, "stage": "image-only",
                                            "error": f"no object: {r.source.get('object_missing')}"})
                masks = {}
                for v, pr in zip(det["views"], det["views2d"].probs):
                    lab = np.argmax(pr, axis=2)
                    masks[v.name] = {"hand": lab == 1, "object": lab == 2}
            t1 = time.perf_counter()
            tr, stats, tms = texture_result(r, args.size, masks=masks)
            t2 = time.perf_counter()
            wdir = out / fdir.name / hname / geom
            rdir = write_result(tr, wdir / "result", overwrite=True)
            cams = [dict(camera_dict(gt.views[h]), modes=["texture", "flat"])]
            if geom == "gt":
                cams += [dict(camera_dict(v), modes=["texture"]) for v in gt.views if v.name != hname]
            parts_here = [p for p in PARTS if getattr(tr, p) is not None]
            doc = render_texture_views(rdir, cams, wdir / "renders", {p: flat[p] for p in parts_here})
            t3 = time.perf_counter()
            rd = wdir / "renders"
            tex, alpha, part = load_render(rd, doc, hname, "texture")
            flt, _, _ = load_render(rd, doc, hname, "flat")
            save_vis(out / "vis" / f"{fdir.name}_{hname}_{geom}.png", images[hname], tex, flt, alpha)
            for p, pid in PARTS.items():
                if p not in parts_here:
                    continue
                for method, img in (("texture", tex), ("flat", flt)):
                    s = score(images[hname], insts[hname], img, alpha, pid)
                    if s is not None:
                        rows.append({"frame": fdir.name, "heldout": hname, "part": p, "geometry": geom,
                                     "method": method, **s,
                                     "seen": round(stats[p].seen_fraction, 4)})
            if geom == "gt":
                for n in bake_names:
                    rimg, ra, rp = load_render(rd, doc, n, "texture")
                    for p, pid in PARTS.items():
                        emax, emean = input_pixel_errors(images[n], insts[n], rimg, ra, rp, pid)
                        inpix[p][0].append(emax)
                        inpix[p][1].append(emean)
            log["timings"].append({"frame": fdir.name, "heldout": hname, "geometry": geom,
                                   "geometry_s": round(t1 - t0, 2), "bake_s": round(t2 - t1, 2),
                                   "render_s": round(t3 - t2, 2), "render_inner_s": doc["timings"]["total_s"],
                                   "n_cameras": len(cams)})
            print(f"  {fdir.name} h={hname} {geom:10s} geometry {t1 - t0:5.1f} s  bake {t2 - t1:4.1f} s  "
                  f"render {t3 - t2:4.1f} s ({len(cams)} cameras)", flush=True)


# ----------------------------------------------------------------------------------------- report
def table(rows: list, inpix: dict, args, n_frames: int, wall: float) -> str:
    out = [f"Leave-one-view-out texture quality, `{args.dataset}`: {n_frames} frames, held-out views per "
           f"frame: {args.heldout} (image-only geometry: first {min(args.recon_frames, n_frames)} frames, "
           f"{'every' if args.recon_heldout >= 8 else args.recon_heldout} held-out view(s) each), "
           f"texture {args.size}², bake from the 7 other views. "
           f"Metrics on the held-out view's pixels where the GT instance mask is set and the render covers; "
           f"medians over held-out views.", "",
           "| part | geometry | method | PSNR median (dB) | SSIM median | cover median | n views |",
           "|---|---|---|---|---|---|---|"]
    for p in PARTS:
        for geom in ("gt", "image-only"):
            for method in ("texture", "flat"):
                sel = [r for r in rows if r["part"] == p and r["geometry"] == geom and r["method"] == method]
                if not sel:
                    continue
                ps = np.median([r["psnr"] for r in sel])
                ss = np.nanmedian([r["ssim"] for r in sel])
                cv = np.median([r["cover"] for r in sel])
                out.append(f"| {p} | {geom} | {method} | {ps:.2f} | {ss:.3f} | {cv:.2f} | {len(sel)} |")
    out += ["", "Texture vs input pixels (GT geometry, textured mesh rendered into its own 7 bake views, "
            "pixels where the eroded GT mask, the render's part id and full coverage agree; goal: median ≤ 0.1):", "",
            "| part | median abs err (max over RGB) | median abs err (mean over RGB) | p90 (max over RGB) | pixels | goal met |",
            "|---|---|---|---|---|---|"]
    for p in PARTS:
        if not inpix[p][0]:
            continue
        emax, emean = np.concatenate(inpix[p][0]), np.concatenate(inpix[p][1])
        if not len(emax):
            continue
        m = float(np.median(emax))
        out.append(f"| {p} | {m:.4f} | {np.median(emean):.4f} | {np.percentile(emax, 90):.4f} | {len(emax)} | "
                   f"{'yes' if m <= 0.1 else 'no'} |")
    out += ["", f"Wall time {wall:.0f} s."]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--frames", type=int, default=None, help="first N complete frames (default all)")
    ap.add_argument("--size", type=int, choices=(512, 1024), default=512)
    ap.add_argument("--heldout", default="2", help="held-out views per frame (an integer) or 'all'")
    ap.add_argument("--recon-frames", type=int, default=10 ** 9)
    ap.add_argument("--recon-heldout", type=int, default=10 ** 9)
    ap.add_argument("--out", type=Path, default=Path("/tmp/texq"))
    args = ap.parse_args(argv)

    from hoi_core.infer.image_only import Estimator

    t0 = time.perf_counter()
    ids = frame_ids(args.dataset)
    if args.frames:
        ids = ids[:args.frames]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "vis").mkdir(exist_ok=True)
    est = Estimator.load(need_resolver=False) if args.recon_frames > 0 else None
    rows, inpix = [], {p: ([], []) for p in PARTS}
    log = {"failures": [], "timings": []}
    for i, fid in enumerate(ids):
        print(f"frame {fid} ({i + 1}/{len(ids)})", flush=True)
        run_frame(args.dataset / "frames" / fid, i, args, est, args.out, rows, inpix, log)
    wall = time.perf_counter() - t0
    md = table(rows, inpix, args, len(ids), wall)
    if log["failures"]:
        md += "\n\nFailures:\n" + "\n".join(f"- {f['frame']} h={f['heldout']} {f['stage']}: {f['error']}"
                                             for f in log["failures"])
    print()
    print(md)
    (args.out / "table.md").write_text(md + "\n")
    (args.out / "results.json").write_text(json.dumps(
        {"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows, **log, "wall_s": wall}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
