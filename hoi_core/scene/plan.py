"""Planning: a job TOML → a planned job folder the renderer consumes (docs/jobs.md).

Layout written into ``DIR``::

    job.toml                 copy of the job file (a later run must use the same job)
    plan.json                {"format": "hoi-plan", "version": 1, "job": ..., "n_frames": N,
                              "frames": [{"id": "000000", "index": 0, "split": "train",
                                          "scene": "plan/000000/scene.json"}, ...]}
                             (the frames planned so far, sorted by id)
    plan/000000/scene.json   SceneSpec + hand.npz, object.npz, distractor_00.npz, ...
    textures/<name>.png      every scikit-image picture a planned scene references (RGB, 8 bit)
    plan_failures.jsonl      one line per failed frame attempt {"id", "seed", "error"}
    grasps/                  the grasp library (hoi_core.grasp.library), unless --grasp-cache
                             puts it elsewhere: one entry per object, shared by shards and reruns

Frame ``i`` is planned from a seed derived from (job seed, i) only, so any shard, any order and
any rerun gives byte-identical ``scene.json`` files. Each frame is composed in a temporary folder
and renamed into place when complete; frames already planned are skipped, so a killed run
resumes. A frame that fails is logged, counted and retried on the next run; it never stops the
job.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
import traceback
from dataclasses import dataclass, field

from hoi_core import atomic
from hoi_core.data.format import PLAN_FORMAT, PLAN_VERSION, read_json, read_plan  # noqa: F401 (read_plan re-exported)
from hoi_core.errors import InputError
from hoi_core.scene import spec as S

log = logging.getLogger("hoi.plan")



@dataclass
class PlanReport:
    out_dir: str
    n_frames: int  # frames of the job
    shard: tuple | None
    planned: list = field(default_factory=list)  # ids planned by this run
    skipped: list = field(default_factory=list)  # ids already planned
    failed: list = field(default_factory=list)  # (id, error)
    seconds: float = 0.0
    grasp_cache: str | None = None  # the grasp library folder (None: no library)
    library: dict = field(default_factory=dict)  # entries synthesised / read from disk, seconds
    skipped_sources: dict = field(default_factory=dict)  # source -> {"frames": n, "error": msg}

    def summary(self) -> str:
        sh = f" shard {self.shard[0]}/{self.shard[1]}" if self.shard else ""
        rate = len(self.planned) / self.seconds if self.seconds > 0 and self.planned else 0.0
        out = (f"planned {len(self.planned)}, already planned {len(self.skipped)}, failed "
               f"{len(self.failed)} of {self.n_frames} frames{sh} in {self.seconds:.1f} s "
               f"({rate:.2f} frames/s) -> {self.out_dir}")
        if self.grasp_cache is not None:
            lib = self.library
            out += (f"; grasp library {self.grasp_cache}: {lib.get('synthesised', 0)} object(s) synthesised "
                    f"({lib.get('synth_seconds', 0.0):.1f} s), {lib.get('disk', 0)} read from disk")
        if self.skipped_sources:
            parts = [f"{os.path.basename(s)} in {d['frames']} frame(s) ({d['error']})"
                     for s, d in sorted(self.skipped_sources.items())]
            out += f"; unusable sources skipped: {len(self.skipped_sources)}: " + "; ".join(parts)
        return out

    def count_skips(self, spec: dict) -> None:
        count_skipped_sources(self.skipped_sources, (spec.get("meta") or {}).get("skipped_sources", []))


def count_skipped_sources(acc: dict, skipped) -> None:
    """Add a frame's ``meta.skipped_sources`` to ``acc`` (source -> {"frames", "error"})."""
    for d in skipped:
        e = acc.setdefault(d["source"], {"frames": 0, "error": d["error"]})
        e["frames"] += 1


def parse_shard(text) -> tuple[int, int] | None:
    """``"i/n"`` (0 <= i < n) → (i, n); ``None`` → ``None``. Shard i holds frames with
    index % n == i (``hoi_core.cli.args.parse_shard``)."""
    from hoi_core.cli.args import parse_shard as parse

    if text is None:
        return None
    try:
        return parse(text)
    except ValueError as e:
        raise InputError(str(e)) from None


def shard_frames(n_frames: int, shard) -> list[int]:
    """The job indices of ``shard``'s frames (``hoi_core.cli.args.in_shard``; None: all)."""
    from hoi_core.cli.args import in_shard

    return [k for k in range(n_frames) if in_shard(k, shard)]


class _Lock:
    """An exclusive advisory lock on ``path`` (shards updating plan.json); a no-op without fcntl."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        self.f = open(self.path, "a+")
        try:
            import fcntl

            fcntl.flock(self.f.fileno(), fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover (Windows)
            pass
        return self

    def __exit__(self, *exc):
        try:
            import fcntl

            fcntl.flock(self.f.fileno(), fcntl.LOCK_UN)
        except ImportError:  # pragma: no cover
            pass
        self.f.close()


def _install_job(job_path: str, out_dir: str) -> None:
    with open(job_path, "rb") as f:
        data = f.read()
    dst = os.path.join(out_dir, "job.toml")
    if os.path.exists(dst):
        with open(dst, "rb") as f:
            old = f.read()
        if old != data:
            raise InputError(f"{out_dir}: already holds a different job (job.toml differs from "
                             f"{job_path}); use a new --out folder or the same job file")
        return
    atomic.write_bytes(dst, data)


def frame_is_planned(out_dir: str, fid: str) -> bool:
    p = os.path.join(out_dir, "plan", fid, "scene.json")
    if not os.path.isfile(p):
        return False
    try:
        S.load(p, check_meshes=True)
    except S.SpecError:
        return False
    return True


def export_textures(spec: dict, tex_dir: str) -> list[str]:
    """Write every ``skimage:<name>`` picture the spec uses to ``tex_dir/<name>.png`` (once;
    :func:`hoi_core.scene.textures.export_skimage_textures`, the renderer's exporter too)."""
    from hoi_core.scene.textures import export_skimage_textures

    return export_skimage_textures(spec, tex_dir)


def plan_frame(job, i: int, out_dir: str, library=None) -> dict:
    """Compose frame ``i`` of ``job`` into ``out_dir/plan/<id>/`` (atomic rename of a temporary
    folder). ``library``: the grasp library (with ``[grasp].library``). Returns the spec."""
    from hoi_core.scene.sample import compose_scene

    fid = job.frame_id(i)
    split = job.frame_split(i)
    plan_root = os.path.join(out_dir, "plan")
    # an existing folder is a broken leftover (frame_is_planned said no): replace it
    with atomic.atomic_dir(os.path.join(plan_root, fid), existing="replace", prefix=f".{fid}.tmp-") as tmp:
        spec = compose_scene(job.frame_seed(i), job.frame_settings(split), out_dir=tmp,
                             scene_id=fid, split=split, library=library)
        export_textures(spec, os.path.join(out_dir, "textures"))
    return spec


def _remove_leftovers(job, out_dir: str, shard) -> None:
    """Temporary frame folders a killed run left behind (only this shard's frames)."""
    root = os.path.join(out_dir, "plan")
    if not os.path.isdir(root):
        return
    mine = {job.frame_id(i) for i in shard_frames(job.frames, shard)}
    for name in os.listdir(root):
        if name.startswith(".") and ".tmp-" in name and name[1:].split(".tmp-")[0] in mine:
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)


def _planned_frames(job, out_dir: str) -> list[dict]:
    out = []
    for i in range(job.frames):
        fid = job.frame_id(i)
        if os.path.isfile(os.path.join(out_dir, "plan", fid, "scene.json")):
            out.append({"id": fid, "index": i, "split": job.frame_split(i),
                        "scene": f"plan/{fid}/scene.json"})
    return out


def write_plan_doc(out_dir: str, name: str, seed: int, n_frames: int, frames) -> dict:
    """Write ``plan.json`` (frames sorted by id) under the planner's lock; the one writer of the format."""
    frames = sorted(frames, key=lambda fr: fr["id"])
    with _Lock(os.path.join(out_dir, ".plan.lock")):
        doc = {"format": PLAN_FORMAT, "version": PLAN_VERSION, "job": name, "seed": seed,
               "n_frames": n_frames, "frames": frames}
        atomic.write_text(os.path.join(out_dir, "plan.json"), json.dumps(doc, indent=1) + "\n")
    return doc


def write_plan_index(job, out_dir: str) -> dict:
    """(Re)write ``plan.json`` from the frames on disk, under a lock so shards do not race."""
    return write_plan_doc(out_dir, job.name, job.seed, job.frames, _planned_frames(job, out_dir))


def _keep_folder_planner(job, out_dir: str):
    """A folder with frames planned before grasp libraries and object pools (their meta has
    neither ``grasp_source`` nor ``object_pool``) keeps that planner for the frames still to plan:
    ``[objects].pool`` and ``[grasp].library`` default to 0 and false there unless the job sets
    them, so a resumed folder stays one dataset (and its frames reproduce byte for byte)."""
    from dataclasses import replace

    raw = job.raw or {}
    if "pool" in raw.get("objects", {}) and "library" in raw.get("grasp", {}):
        return job
    root = os.path.join(out_dir, "plan")
    names = sorted(n for n in os.listdir(root) if not n.startswith(".")) if os.path.isdir(root) else []
    for name in names:
        try:
            meta = read_json(os.path.join(root, name, "scene.json"), "a planned SceneSpec",
                             want_object=True).get("meta") or {}
        except InputError:   # a planned frame whose scene.json cannot be read says nothing of its planner
            continue
        if "grasp_source" in meta or "object_pool" in meta:
            return job
        st = job.settings
        kw = {}
        if "pool" not in raw.get("objects", {}):
            kw["object_pool"] = 0
        if "library" not in raw.get("grasp", {}):
            kw["grasp_library"] = False
        log.warning("%s holds frames planned before grasp libraries and object pools: the frames still to "
                    "plan keep that planner (%s); set [objects].pool and [grasp].library in a new folder "
                    "to use them", out_dir, ", ".join(f"{k} = {v}" for k, v in kw.items()))
        return replace(job, settings=replace(st, **kw))
    return job


def plan_job(job_path, out_dir, shard=None, progress: bool = False, limit: int | None = None,
             grasp_cache=None) -> PlanReport:
    """Plan the frames of ``job_path`` (those of ``shard`` = (i, n) or "i/n") into ``out_dir``.

    Skips frames already planned; logs failures to ``plan_failures.jsonl`` and counts them in the
    report without stopping. ``limit`` plans at most that many new frames (for tests/previews).
    ``grasp_cache``: the grasp library folder (default ``out_dir/grasps``; any folder, shared by
    shards and jobs, may be given: entries are keyed by object, hand and settings)."""
    from hoi_core.scene.job import load_job

    t0 = time.perf_counter()
    job_path, out_dir = os.fspath(job_path), os.fspath(out_dir)
    job = load_job(job_path)
    shard = parse_shard(shard)
    os.makedirs(out_dir, exist_ok=True)
    _install_job(job_path, out_dir)
    report = PlanReport(out_dir=out_dir, n_frames=job.frames, shard=shard)
    job = _keep_folder_planner(job, out_dir)
    library = None
    if job.settings.grasp_library:
        from hoi_core.grasp.library import GraspLibrary

        report.grasp_cache = os.path.abspath(os.fspath(grasp_cache) if grasp_cache is not None
                                             else os.path.join(out_dir, "grasps"))
        library = GraspLibrary(report.grasp_cache)
    _remove_leftovers(job, out_dir, shard)
    todo = []
    for i in shard_frames(job.frames, shard):
        (report.skipped if frame_is_planned(out_dir, job.frame_id(i)) else todo).append(i)
    report.skipped = [job.frame_id(i) for i in report.skipped]
    if limit is not None:
        todo = todo[:limit]
    from hoi_core import progress as progress_lines

    bar = None
    if progress_lines.enabled():
        progress_lines.emit("plan", 0, len(todo), failed=0, already=len(report.skipped))
    elif progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="frame", desc="plan", dynamic_ncols=True)
    try:
        for k, i in enumerate(todo, 1):
            fid = job.frame_id(i)
            try:
                spec = plan_frame(job, i, out_dir, library)
                report.planned.append(fid)
                report.count_skips(spec)
            except KeyboardInterrupt:
                raise
            except Exception as e:  # a failing frame must not stop the job: log and count it
                msg = f"{type(e).__name__}: {e}"
                log.warning("frame %s failed: %s", fid, msg)
                log.debug("%s", traceback.format_exc())
                report.failed.append((fid, msg))
                with open(os.path.join(out_dir, "plan_failures.jsonl"), "a", encoding="utf-8") as f:
                    f.write(json.dumps({"id": fid, "seed": job.frame_seed(i), "error": msg}) + "\n")
            if bar is not None:
                bar.update(1)
                bar.set_postfix(failed=len(report.failed))
            progress_lines.emit("plan", k, len(todo), failed=len(report.failed))
    finally:
        if bar is not None:
            bar.close()
        write_plan_index(job, out_dir)
        report.seconds = time.perf_counter() - t0
        if library is not None:
            report.library = dict(library.stats)
    return report


__all__ = ["plan_job", "plan_frame", "parse_shard", "shard_frames", "read_plan", "write_plan_index",
           "export_textures", "frame_is_planned", "PlanReport"]
