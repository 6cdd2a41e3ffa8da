"""``hoi demo --out OUT``: the main job, end to end, on a built-in default.

1. plan one scene with an object of a category the shipped model never saw in training, and render
   8 views with all ground-truth passes (``hoi render``);
2. export the frame's ground truth as a Result (``hoi result from-frame``);
3. reconstruct hand and object from 1, 2, 4 and 8 views with the image-only route (``hoi reconstruct``:
   images and cameras only; shipped segmenter, keypoint net, hand fit, hull and resolver), with iHOI
   (``--method ihoi``: the fitted hand, the object SDF conditioned on it; when its shipped weights are
   installed) and, beside them, with the shipped SVHO model under its own protocol (annotated wrist);
4. evaluate every reconstruction against the ground truth (Chamfer cm², F-score; ``hoi eval meshes``
   protocols, both ``hand-frame`` and ``gf`` alignment; hand MPJPE for the image-only route);
5. write a contact sheet PNG (the views, the ground truth, each reconstruction) and a ``.blend`` with
   every result imported through the add-on.
"""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int

import json
import os

import numpy as np
import subprocess
import sys
import time
from pathlib import Path

from hoi_core import atomic
from hoi_core.errors import HoiError, InputError

REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_CHECKPOINT = REPO_ROOT / "hoi_core" / "models" / "weights" / "svho_cpu.safetensors"
VIEW_COUNTS = (1, 2, 4, 8)
METHODS = ("image-only", "ihoi", "svho")

DEMO_JOB = """\
# Written by `hoi demo`: one frame, {views} views, an object category unseen in training;
# cameras, lights and rendering as render_jobs/jobs/svho_cpu.toml (the shipped model's training set).
[job]
name = "hoi-demo"
frames = 1
seed = {seed}

[render]
width = {size}
height = {size}
samples = 16
denoise = false

[scene]
views = {views}
rig = "dexycb"
clutter = [0, 1]
side = "right"
held_prob = 1.0
distance = [0.5, 0.9]
hfov_deg = [30, 45]

[objects]
categories = [{category}]
distractors = ["can", "box", "ball"]

[splits]
train = 0.0
val = 0.0
test = 1.0

[grasp]
fast = true
candidates = 2
attempts = 3
"""


def register(sub) -> None:
    p = sub.add_parser("demo", help="the main job: render a scene, reconstruct from 1/2/4/8 views, evaluate",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--checkpoint", default=None,
                   help=f"SVHO checkpoint (default: the shipped {SHIPPED_CHECKPOINT.relative_to(REPO_ROOT)})")
    p.add_argument("--segmenter", default=None, help="image-only route: segmenter checkpoint (default: shipped)")
    p.add_argument("--keypoints", default=None, help="image-only route: keypoint checkpoint (default: shipped)")
    p.add_argument("--resolver", default=None, help="image-only route: hull resolver checkpoint (default: shipped)")
    p.add_argument("--seed", type=non_negative_int, default=3, help="scene seed (default 3)")
    p.add_argument("--category", default="mug",
                   help="object category, unseen in training by default (mug)")
    p.add_argument("--size", type=int, default=256,
                   help="rendered image size in pixels (default 256, as the shipped 2D networks' training set)")
    p.add_argument("--no-blend", action="store_true", help="skip the .blend and the preview renders")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def _step(i: int, n: int, text: str) -> float:
    print(f"[{i}/{n}] {text}", flush=True)
    return time.perf_counter()


def _done(t0: float, extra: str = "") -> None:
    print(f"      done in {time.perf_counter() - t0:.1f} s{(' — ' + extra) if extra else ''}", flush=True)


def _metrics_row(ev: dict, part: str) -> dict:
    """One part's figures from an ``evaluate_paths(..., part="both")`` record (None where it failed)."""
    failed = [f for f in ev.get("failures", []) if f.get("part") in (part, None)]
    return {"chamfer_cm2": (ev.get("chamfer_cm2") or {}).get(part), "fscore": (ev.get("fscore") or {}).get(part) or {},
            "failed": bool(failed), "failures": failed}


def run(args) -> int:
    from hoi_core.objects import CATEGORIES

    if args.category not in CATEGORIES:
        raise InputError(f"--category {args.category!r}: choose one of {', '.join(sorted(CATEGORIES))}")
    if args.size < 64 or args.size > 2048:
        raise InputError(f"--size {args.size}: use 64..2048 pixels")
    ckpt = Path(args.checkpoint) if args.checkpoint else SHIPPED_CHECKPOINT
    if not ckpt.is_file():
        raise InputError(f"checkpoint {ckpt} not found (train one with `hoi train svho`, see docs/svho.md)")
    # load every model before minutes of rendering: a bad checkpoint fails now
    from hoi_core.infer.image_only import DEFAULT_OBJECT_MODE, Estimator
    from hoi_core.models.svho import SVHO
    est = Estimator.load(args.segmenter, args.keypoints, args.resolver,
                         need_resolver=DEFAULT_OBJECT_MODE != "hull")
    model, meta = SVHO.load(ckpt)
    from hoi_core.models.weights import FILES, HERE
    ihoi_model = None
    if (HERE / FILES["ihoi"]).is_file():
        from hoi_core.models.ihoi import IHOI
        ihoi_model, _ = IHOI.load(HERE / FILES["ihoi"])
    else:
        print(f"note: no shipped iHOI model ({HERE / FILES['ihoi']}); the demo leaves iHOI out", flush=True)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    n_steps = 5 if args.no_blend else 6
    t_all = time.perf_counter()

    # 1. plan + render
    t0 = _step(1, n_steps, f"plan and render one scene ({args.category}, 8 views, {args.size}²) -> {out / 'dataset'}")
    job = out / "demo_job.toml"
    job.write_text(DEMO_JOB.format(seed=args.seed, size=args.size, views=8, category=json.dumps(args.category)))
    from hoi_core.cli.render import render_command
    from hoi_core.scene.plan import plan_job

    dataset = out / "dataset"
    report = plan_job(str(job), str(dataset), progress=True)
    if report.failed:
        raise HoiError(f"planning the demo scene failed: {report.summary()}")
    r = subprocess.run(render_command(str(dataset)))
    frames = sorted((dataset / "frames").glob("[0-9]*"))
    if r.returncode != 0 or not frames:
        raise HoiError(f"rendering {dataset} failed (exit {r.returncode}); see {dataset / 'errors.jsonl'}")
    frame = frames[0]
    _done(t0, str(frame))

    # 2. ground truth as a result
    t0 = _step(2, n_steps, "export the ground truth as a result")
    from hoi_core.result import from_frame, write_result

    results = out / "results"
    gt_dir = write_result(from_frame(frame), results / "ground_truth", overwrite=True)
    _done(t0, str(gt_dir))

    # 3. reconstruct from 1, 2, 4, 8 views: the image-only route, and SVHO beside it
    t0 = _step(3, n_steps, f"reconstruct from {', '.join(map(str, VIEW_COUNTS))} views: image-only route "
                           f"(images + cameras only), iHOI (estimated hand) and SVHO ({ckpt.name}, annotated wrist)")
    from hoi_core.infer.ihoi import reconstruct_ihoi
    from hoi_core.infer.image_only import reconstruct_image_only
    from hoi_core.infer.reconstruct import reconstruct_frame

    rec_dirs = {}
    for n in VIEW_COUNTS:
        views = ",".join(str(i) for i in range(n))
        for method in METHODS:
            if method == "ihoi" and ihoi_model is None:
                continue
            t1 = time.perf_counter()
            try:
                if method == "image-only":
                    result, _ = reconstruct_image_only(frame, views=views, est=est)
                elif method == "ihoi":
                    result, _ = reconstruct_ihoi(frame, views=views, est=est, model=ihoi_model)
                else:
                    result, _ = reconstruct_frame(frame, ckpt, views=views, model=model, meta=meta)
            except HoiError as e:
                print(f"      {method}, {n} view(s): no reconstruction ({e})", flush=True)
                continue
            rec_dirs[(method, n)] = write_result(result, results / f"{method.replace('-', '_')}_{n}views",
                                                 overwrite=True)
            print(f"      {method}, {n} view(s): {time.perf_counter() - t1:.2f} s -> {rec_dirs[(method, n)]}",
                  flush=True)
    _done(t0)

    # 4. evaluate
    t0 = _step(4, n_steps, "evaluate against the ground truth (hand-frame and gf alignment)")
    from hoi_core.data.frames import read_json
    from hoi_core.eval.evaluate import evaluate_paths
    from hoi_core.result import read_result

    joints_gt = np.asarray(read_json(frame / "annotations.json", "annotations")["hand"]["joints3d_world"])
    metrics = {"frame": str(frame), "category": args.category, "checkpoint": str(ckpt),
               "models": est.paths, "rows": []}
    for n in VIEW_COUNTS:
        for method in METHODS:
            if method == "ihoi" and ihoi_model is None:
                continue
            for align in ("hand-frame", "gf"):
                row = {"method": method, "views": n, "alignment": align}
                d = rec_dirs.get((method, n))
                if d is None:
                    row.update({"hand": {"failed": True}, "object": {"failed": True}})
                else:
                    ev = evaluate_paths(d, gt_dir, part="both", align=align, seed=0)
                    row.update({"hand": _metrics_row(ev, "hand"), "object": _metrics_row(ev, "object")})
                    jw = read_result(d).joints_w
                    if jw is not None:
                        row["hand"]["mpjpe_mm"] = float(np.linalg.norm(jw - joints_gt, axis=-1).mean() * 1000)
                metrics["rows"].append(row)
    _write_json(out / "metrics.json", metrics)
    table = _metrics_table(metrics["rows"])
    atomic.write_text(out / "metrics.md", table + "\n")
    print(table)
    _done(t0, str(out / "metrics.json"))

    # 5. contact sheet (and 6. the .blend, whose previews feed the sheet)
    previews = {}
    if not args.no_blend:
        t0 = _step(5, n_steps, "import every result into Blender through the add-on -> demo.blend")
        previews = _blend_and_previews(out, gt_dir, rec_dirs)
        _done(t0, str(out / "demo.blend"))
    t0 = _step(n_steps, n_steps, "contact sheet")
    sheet = _contact_sheet(out, frame, previews)
    _done(t0, str(sheet))
    print(f"demo finished in {time.perf_counter() - t_all:.0f} s; outputs in {out}:")
    outputs = {}
    for name in ("dataset", "results", "metrics.json", "metrics.md", "contact_sheet.png", "demo.blend"):
        if (out / name).exists():
            print(f"  {out / name}")
            outputs[name] = str(out / name)
    from hoi_core.cli import jsonout
    from hoi_core.cli.eval import plain
    jsonout.emit(args, plain({"out": str(out), "outputs": outputs, "seconds": time.perf_counter() - t_all,
                              "frame": metrics["frame"], "rows": metrics["rows"]}))
    return 0


def _write_json(path: Path, obj) -> None:
    atomic.write_json(path, obj, indent=2, newline=False)


def _fmt(v, digits=3) -> str:
    return "fail" if v is None else f"{v:.{digits}f}"


def _metrics_table(rows: list[dict]) -> str:
    lines = ["| method | views | alignment | hand MPJPE (mm) | hand CD (cm²) | hand F@1mm | hand F@5mm | object CD (cm²) "
             "| object F@5mm | object F@10mm |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        h, o = r["hand"], r["object"]
        hf, of = h.get("fscore") or {}, o.get("fscore") or {}
        mp = _fmt(h.get("mpjpe_mm"), 1) if "mpjpe_mm" in h else "—"
        lines.append(f"| {r.get('method', 'svho')} | {r['views']} | {r['alignment']} | {mp} | {_fmt(h.get('chamfer_cm2'))} | {_fmt(hf.get('1mm'))} | "
                     f"{_fmt(hf.get('5mm'))} | {_fmt(o.get('chamfer_cm2'))} | {_fmt(of.get('5mm'))} | "
                     f"{_fmt(of.get('10mm'))} |")
    return "\n".join(lines)


def _blend_and_previews(out: Path, gt_dir: Path, rec_dirs: dict) -> dict:
    """Import all results into one .blend with the add-on (a bpy subprocess) and render a preview of
    each through view 0's camera. Returns {label: png path}."""
    items = [("ground truth", str(gt_dir))] + [(f"{m} {n} view{'s' if n > 1 else ''}", str(d))
                                               for (m, n), d in rec_dirs.items()]
    spec = out / "previews" / "items.json"
    spec.parent.mkdir(exist_ok=True)
    spec.write_text(json.dumps({"items": items, "blend": str(out / "demo.blend"),
                                "preview_dir": str(spec.parent)}))
    env = dict(os.environ)
    env.setdefault("BLENDER_USER_RESOURCES", str(out / ".blender_user"))
    env.setdefault("XDG_CACHE_HOME", str(out / ".cache"))
    r = subprocess.run([sys.executable, "-m", "render_jobs.preview", str(spec)], env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-8:])
        raise HoiError(f"importing the results into Blender failed:\n{tail}")
    from hoi_core.data.format import read_json

    done = read_json(spec.with_name("previews.json"), "the Blender previews", error=HoiError, want_object=True)
    return {label: Path(p) for label, p in done.items()}


def _contact_sheet(out: Path, frame: Path, previews: dict) -> Path:
    from PIL import Image, ImageDraw

    tile = 192
    views = sorted((frame / "views").iterdir())
    row1 = [(f"view {v.name}", Image.open(v / "rgb.png").convert("RGB")) for v in views]
    gt = [(label, Image.open(p).convert("RGB")) for label, p in previews.items() if label == "ground truth"]
    rows = [row1]
    for method in METHODS:
        r = gt + [(label, Image.open(p).convert("RGB")) for label, p in previews.items() if label.startswith(method)]
        if len(r) > len(gt):
            rows.append(r)
    cols = max(len(r) for r in rows)
    sheet = Image.new("RGB", (cols * tile, len(rows) * (tile + 18)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for ri, row in enumerate(rows):
        for ci, (label, im) in enumerate(row):
            im = im.resize((tile, tile), Image.BILINEAR)
            y = ri * (tile + 18)
            sheet.paste(im, (ci * tile, y + 18))
            draw.text((ci * tile + 4, y + 3), label, fill=(0, 0, 0))
    path = out / "contact_sheet.png"
    atomic.write_with(path, lambda tmp: sheet.save(tmp, format="PNG"))
    return path
