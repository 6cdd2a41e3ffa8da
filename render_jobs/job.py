"""Render a planned job folder: shards, resume, progress, per-frame error log.

``render_job(DIR)`` renders every frame of ``DIR/plan.json`` that is not complete yet:

- ``shard=(i, n)`` takes the frames whose job index k has k % n == i (0-based, disjoint, covering);
  shards may run at the same time on the same folder.
- resume: a frame is complete when ``frames/<id>/`` exists (it is renamed into place only after
  every file is written); a complete frame missing from ``index.jsonl`` (killed between rename and
  append) gets its line on restart; ``frames/.tmp-<id>/`` of this shard's frames are deleted.
- a frame that raises is logged to ``errors.jsonl`` (id, error, traceback) and the job goes on;
  it is retried on the next run.
- memory stays flat: the Blender session is reset to factory settings before every frame.
"""
from __future__ import annotations

from hoi_core.cli.args import in_shard, parse_shard as parse_shard_text, positive_int

import json
import os
import sys
import time
import traceback

from hoi_core import progress as progress_lines
from hoi_core.data import format as fmt
from hoi_core.scene import spec as spec_mod
from hoi_core.scene import textures
from render_jobs import build, compat, passes, writer


class JobError(RuntimeError):
    """A planned folder that cannot be rendered at all (missing or bad plan.json, bad shard)."""


def parse_shard(text: str | None) -> tuple[int, int]:
    """``--shard i/n`` → (i, n) (``hoi_core.cli.args.parse_shard``); ``None`` → (0, 1)."""
    if text is None:
        return 0, 1
    try:
        return parse_shard_text(text)
    except ValueError as e:
        raise JobError(str(e)) from None


def load_plan(root: str) -> list[dict]:
    """The frames of ``root/plan.json`` (checked by ``hoi_core.data.format.read_plan``)."""
    try:
        return fmt.read_plan(root)["frames"]
    except fmt.PlanError as e:
        raise JobError(str(e)) from None


def read_index(root: str) -> list[dict]:
    """The index entries (the readers' rule, ``fmt.read_index``: a bad line is logged and skipped)."""
    path = os.path.join(root, fmt.INDEX)
    return fmt.read_index(path) if os.path.exists(path) else []


def ensure_dataset_json(root: str) -> None:
    """Write DIR/dataset.json, or check that the one there is this renderer's format version (frames
    of two versions never share a folder)."""
    path = os.path.join(root, fmt.DATASET_JSON)
    if not os.path.exists(path):
        writer.write_json(path, fmt.dataset_info())
        return
    try:
        v = fmt.read_json(path, "the dataset's format", error=JobError, want_object=True).get("version")
    except JobError as e:
        raise JobError(f"{e}; remove it to start the dataset again") from None
    if v != fmt.VERSION:
        raise JobError(f"{path}: this folder holds a {fmt.FORMAT} version {v!r} dataset and this renderer "
                       f"writes version {fmt.VERSION}; render into a new folder (readers still read version {v!r})")


#: the pictures a spec names (hoi_core.scene.textures, the planner's rule too)
texture_refs = textures.texture_refs


def ensure_textures(spec: dict, tex_dir: str) -> None:
    """Export missing ``skimage:<name>`` pictures to ``tex_dir/<name>.png`` when scikit-image is
    importable (the project venv), with the planner's exporter (hoi_core.scene.textures). Inside a
    stock Blender the files must come from ``hoi plan``."""
    try:
        textures.export_skimage_textures(spec, tex_dir, lambda path, img: writer.write_png(path, img, srgb=True))
    except ImportError:
        return  # build.resolve_image raises a clear error naming the missing file


class Progress:
    """tqdm when importable (frames/s and ETA), else a plain line per frame on stderr; with
    ``HOI_PROGRESS=json`` one machine-readable line per frame instead (``hoi_core/progress.py``)."""

    def __init__(self, total: int, initial_done: int, enabled: bool, desc: str):
        self.total, self.n, self.enabled = total, 0, enabled
        self.t0 = time.perf_counter()
        self.bar = None
        self.lines = progress_lines.enabled()
        if self.lines:
            self.enabled = enabled = False
            progress_lines.emit("render", 0, total, failed=0, already=initial_done)
        if enabled:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, dynamic_ncols=True)
            except ImportError:
                self.bar = None
        self.desc = desc
        if enabled and initial_done:
            print(f"{desc}: {initial_done} frame(s) already complete, {total} to render", file=sys.stderr)

    def update(self, failed: int) -> None:
        self.n += 1
        if self.lines:
            progress_lines.emit("render", self.n, self.total, failed=failed)
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix(failed=failed)
            self.bar.update(1)
            return
        dt = time.perf_counter() - self.t0
        rate = self.n / dt if dt > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        print(f"{self.desc}: {self.n}/{self.total} frames, {rate:.2f} frames/s, ETA {eta:.0f} s, "
              f"{failed} failed", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def instance_meshes(spec: dict, spec_dir: str, hand_mesh: dict, object_mesh: dict) -> list[dict]:
    """fmt.instance_table entries with world-frame "vertices" and "faces" (the table has none)."""
    out = []
    for it in fmt.instance_table(len(spec["distractors"])):
        if it["class"] == "hand":
            m, T = hand_mesh, spec["hand"]["wTh"]
        elif it["class"] == "object":
            m, T = object_mesh, spec["object"]["wTo"]
        elif it["class"] == "distractor":
            d = spec["distractors"][it["id"] - fmt.INSTANCE_DISTRACTOR0]
            m, T = build.load_mesh(os.path.join(spec_dir, d["mesh"])), d["wTo"]
        else:
            out.append(dict(it))
            continue
        out.append({**it, "vertices": writer.transform(T, m["vertices"]), "faces": m["faces"]})
    return out


def render_frame(root: str, frame: dict, device: str, threads: int | None, gt_passes: bool = True) -> dict:
    """Render one planned frame into frames/.tmp-<id>, then rename it into place. Returns the
    index line (not yet appended)."""
    import bpy

    t0 = time.perf_counter()
    spec_path = os.path.join(root, frame["scene"])
    spec = spec_mod.load(spec_path)
    spec_dir = os.path.dirname(os.path.abspath(spec_path))
    tex_dir = fmt.textures_dir(root)
    ensure_textures(spec, tex_dir)
    scene = compat.reset_scene()
    used = compat.select_device(scene, device)
    built = build.build_scene(spec, spec_dir, texture_dirs=[tex_dir, spec_dir], gt_passes=gt_passes,
                              threads=threads)
    scene = built["scene"]
    tmp = fmt.temp_frame_dir(root, frame["id"])
    final = fmt.frame_dir(root, frame["id"])
    writer.remove_tree(tmp)
    os.makedirs(tmp)
    hm = build.load_mesh(os.path.join(spec_dir, spec["hand"]["mesh"]))
    om = build.load_mesh(os.path.join(spec_dir, spec["object"]["mesh"]))
    instances = instance_meshes(spec, spec_dir, hm, om)
    view_stats = []
    for i, (cam_obj, cam) in enumerate(zip(built["cameras"], spec["cameras"])):
        p = passes.render_view(scene, cam_obj, cam, os.path.join(tmp, f"render_{i:02d}.exr"), gt_passes)
        arrays = writer.view_arrays(p, cam, instances) if gt_passes else {"rgb": writer.srgb_encode(p.rgb_linear)}
        view_stats.append(arrays.get("stats"))
        writer.write_view(os.path.join(tmp, "views", fmt.view_name(i)), arrays, cam)
    writer.write_frame_meta(tmp, final, spec, spec_dir, frame, hm, om, bpy.app.version_string,
                            view_stats if gt_passes else None)
    writer.commit_frame(tmp, final)
    return {"id": frame["id"], "split": frame.get("split", "train"), "views": len(spec["cameras"]),
            "seconds": round(time.perf_counter() - t0, 3), "device": used}


def parse_frames(text: str | None) -> list[str] | None:
    """``--frames ID[,ID...]`` → the ids (plain folder names), ``None`` → ``None``."""
    if text is None:
        return None
    ids = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [t for t in ids if not fmt.is_plain_id(t)]
    if not ids or bad:
        raise JobError(f"--frames must list frame ids separated by commas (e.g. 000003,000007), got {text!r}")
    return ids


def render_job(root: str, shard: tuple[int, int] = (0, 1), device: str = "auto", threads: int | None = None,
               progress: bool = True, limit: int | None = None, frames_only: list[str] | None = None) -> dict:
    """Render the missing frames of this shard. Returns {"rendered", "failed", "skipped", "total"}.
    ``frames_only``: only these frame ids (each must be in plan.json; the distributed runner renders
    one frame per task this way)."""
    root = os.path.abspath(root)
    i, n = shard
    frames = load_plan(root)
    # shard by the frame's job index (plan.json of a sharded plan may list only some frames)
    mine = [fr for k, fr in enumerate(frames) if in_shard(fr.get("index", k), shard)]
    if frames_only is not None:
        planned = {fr["id"] for fr in frames}
        missing = [f for f in frames_only if f not in planned]
        if missing:
            raise JobError(f"{os.path.join(root, fmt.PLAN_JSON)}: frame(s) {', '.join(missing[:5])} not planned")
        want = set(frames_only)
        mine = [fr for fr in mine if fr["id"] in want]
    os.makedirs(os.path.join(root, fmt.FRAMES), exist_ok=True)
    ensure_dataset_json(root)
    indexed = {e.get("id") for e in read_index(root)}
    done = set()
    for fr in mine:
        tmp = fmt.temp_frame_dir(root, fr["id"])
        if os.path.exists(tmp):
            writer.remove_tree(tmp)  # stale: a previous run of this shard was killed mid-frame
        if os.path.isdir(fmt.frame_dir(root, fr["id"])):
            done.add(fr["id"])
            if fr["id"] not in indexed:  # killed between the rename and the index append
                writer.append_line(os.path.join(root, fmt.INDEX),
                                   {"id": fr["id"], "split": fr.get("split", "train"), "recovered": True})
    todo = [fr for fr in mine if fr["id"] not in done]
    if limit is not None:
        todo = todo[:limit]
    if device == "gpu" and todo:  # fail once, early, rather than once per frame
        try:
            compat.select_device(compat.reset_scene(), "gpu")
        except RuntimeError as e:
            raise JobError(str(e)) from None
    bar = Progress(len(todo), len(done), progress, f"render {i}/{n}")
    rendered = failed = 0
    try:
        for fr in todo:
            try:
                line = render_frame(root, fr, device, threads)
            except Exception as e:  # log, clean up, go on with the next frame
                failed += 1
                writer.remove_tree(fmt.temp_frame_dir(root, fr["id"]))
                writer.append_line(os.path.join(root, fmt.ERRORS), {
                    "id": fr["id"], "error": f"{type(e).__name__}: {e}",
                    "traceback": traceback.format_exc(), "time": time.time()})
                print(f"frame {fr['id']} failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            else:
                writer.append_line(os.path.join(root, fmt.INDEX), line)
                rendered += 1
            bar.update(failed)
    finally:
        bar.close()
    return {"rendered": rendered, "failed": failed, "skipped": len(done), "total": len(mine)}


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m render_jobs",
                                description="Render a planned HOI job folder (made by `hoi plan`).")
    p.add_argument("dir", help="planned job folder (holds plan.json)")
    p.add_argument("--shard", default=None, help="i/n: render frames whose job index k has k %% n == i (0-based)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "gpu"),
                   help="Cycles device (auto: a GPU when Cycles finds one, else the CPU)")
    p.add_argument("--threads", type=int, default=None, help="Cycles CPU threads (default: all cores)")
    p.add_argument("--limit", type=positive_int, default=None, help="render at most this many frames, then stop")
    p.add_argument("--frames", default=None, metavar="ID[,ID...]",
                   help="render only these planned frames (comma-separated ids)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        summary = render_job(args.dir, parse_shard(args.shard), args.device, args.threads,
                             not args.no_progress, args.limit, parse_frames(args.frames))
    except (JobError, spec_mod.SpecError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary), flush=True)
    return 1 if summary["failed"] else 0
