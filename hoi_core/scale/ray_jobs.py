"""Plan and render a job on a Ray cluster: ``hoi plan|render JOB.toml --out DIR --ray ADDRESS|auto|local``.

The same per-frame functions as a local run, one Ray task per frame and stage:

- **plan task** (1 CPU): ``hoi_core.scene.plan.plan_frame`` — frame ``i`` from the seed of (job seed, i),
  composed in a temporary folder and renamed into place; the grasp library folder (default ``DIR/grasps``,
  or ``--grasp-cache``) is shared by every worker through its file locks (an object is synthesised once;
  an entry's content depends only on its key, so a worker that cannot see the folder makes the same one).
- **render task** (``--cpus-per-task`` CPUs, 1 GPU with ``--device gpu``): the renderer's own command,
  ``python -m render_jobs DIR --frames ID`` (or ``BLENDER -b -P render_jobs/run.py``) in a child process that
  dies with its worker — so bpy never loads into a Ray worker and a frame is written exactly as a local
  ``hoi render`` writes it (temporary folder, rename, one index line).

The driver submits the plan tasks, rewrites ``plan.json`` (under the planner's lock, from the frames on
disk) as frames get planned, submits each planned frame's render task, and shows progress. The dataset is
byte-identical to a local run of the same job (frame files; ``index.jsonl`` lines carry timings and come in
completion order). Resume: a rerun skips what is complete (planned: ``plan/<id>/scene.json`` loads;
rendered: ``frames/<id>/`` exists and is indexed); a killed worker's task is retried by Ray
(``--max-retries``), its temporary folders are removed first; a killed driver leaves only temporary folders,
removed by the next run. A frame whose task raises is logged (``plan_failures.jsonl`` / ``errors.jsonl``),
counted, and retried on the next run, as locally.

Output must be one folder every worker sees (a network file system), or each node writes its own copy of
``DIR`` and ``hoi dataset merge`` joins them (docs/scale.md).
"""
from __future__ import annotations

import glob
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

from hoi_core.errors import InputError

#: ``--ray local``: start a Ray instance on this machine for this run (``ray.init()`` without an address)
LOCAL = "local"


def _die_with_parent() -> None:  # pragma: no cover (runs in the child between fork and exec)
    """Linux: the render child gets SIGKILL when its Ray worker dies, so a retried task never races
    an orphan writing the same frame."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def plan_task(job, out_dir: str, i: int, grasp_cache: str | None) -> dict:
    """Plan frame ``i`` unless it is planned already. Never raises for a frame's own failure: it is
    logged to ``plan_failures.jsonl`` (as ``hoi plan`` does) and returned as ``{"error": ...}``."""
    from hoi_core.scene.plan import frame_is_planned, plan_frame

    fid = job.frame_id(i)
    if frame_is_planned(out_dir, fid):
        return {"id": fid, "planned": False}
    for tmp in glob.glob(os.path.join(out_dir, "plan", f".{fid}.tmp-*")):  # a killed attempt's leftover
        shutil.rmtree(tmp, ignore_errors=True)
    library = None
    if job.settings.grasp_library:
        from hoi_core.grasp.library import GraspLibrary

        library = GraspLibrary(grasp_cache)
    try:
        spec = plan_frame(job, i, out_dir, library)
    except Exception as e:  # the frame's failure, not the task's: log and count it
        msg = f"{type(e).__name__}: {e}"
        from hoi_core import atomic

        atomic.append_line(os.path.join(out_dir, "plan_failures.jsonl"),
                           {"id": fid, "seed": job.frame_seed(i), "error": msg})
        return {"id": fid, "error": msg}
    return {"id": fid, "planned": True, "skipped_sources": (spec.get("meta") or {}).get("skipped_sources", []),
            "library": dict(library.stats) if library is not None else {}}


def render_task(out_dir: str, fid: str, device: str, threads: int | None, blender: str | None) -> dict:
    """Render planned frame ``fid`` with the renderer's command in a child process. Returns the
    renderer's summary (``failed`` 1 when the frame raised: its traceback is in ``errors.jsonl``)."""
    from hoi_core.cli.jsonout import last_object
    from hoi_core.cli.render import render_command

    cmd = render_command(out_dir, None, device, threads, blender, progress=False, frames=[fid])
    p = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_die_with_parent)
    summary = last_object(p.stdout)
    if not isinstance(summary, dict) or p.returncode not in (0, 1):
        raise RuntimeError(f"renderer exited with {p.returncode} for frame {fid}: {p.stderr.strip()[-1500:]}")
    summary["id"] = fid
    if summary.get("failed"):
        summary["error"] = p.stderr.strip()[-500:]
    return summary


def indexed_ids(out_dir: str) -> set:
    from hoi_core.data import format as fmt

    index = os.path.join(out_dir, fmt.INDEX)
    return {e["id"] for e in fmt.read_index(index)} if os.path.exists(index) else set()


def is_rendered(out_dir: str, fid: str, indexed: set) -> bool:
    """``frames/<id>/`` exists (renamed into place when complete) and ``indexed`` (the ids of
    :func:`indexed_ids`) lists it."""
    from hoi_core.data import format as fmt

    return fid in indexed and os.path.isdir(fmt.frame_dir(out_dir, fid))


def frame_task(job, out_dir: str, i: int, grasp_cache: str | None, render: bool, device: str = "auto",
               threads: int | None = None, blender: str | None = None, job_toml: bytes | None = None) -> dict:
    """One Ray task: plan frame ``i`` (unless planned), then render it on the same node (the renderer
    skips a frame already complete, as on any resume), so a node's own output folder holds both (with
    ``job_toml``, the job file's bytes, written there when missing). Returns {"id", "planned",
    "rendered", "error"?}."""
    from hoi_core.scene.plan import write_plan_index

    os.makedirs(out_dir, exist_ok=True)
    if job_toml is not None and not os.path.exists(os.path.join(out_dir, "job.toml")):
        from hoi_core import atomic   # a node's own copy of DIR must say which job it holds (for the merge)

        atomic.write_bytes(os.path.join(out_dir, "job.toml"), job_toml)
    res = plan_task(job, out_dir, i, grasp_cache)
    if res.get("error") or not render:
        return res
    write_plan_index(job, out_dir)  # the renderer reads the frame's entry from this node's plan.json
    out = render_task(out_dir, res["id"], device, threads, blender)
    return {**res, "rendered": bool(out.get("rendered")),
            **({"error": out.get("error") or "render failed", "stage": "render"} if out.get("failed") else {})}


@dataclass
class RayReport:
    out_dir: str
    n_frames: int
    shard: tuple | None
    address: str
    stages: tuple
    planned: list = field(default_factory=list)
    plan_skipped: list = field(default_factory=list)
    rendered: list = field(default_factory=list)
    render_skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)  # (id, stage, error)
    seconds: float = 0.0
    cluster_cpus: float = 0.0
    library: dict = field(default_factory=dict)
    skipped_sources: dict = field(default_factory=dict)  # source -> {"frames": n, "error": msg}

    def summary(self) -> str:
        sh = f" shard {self.shard[0]}/{self.shard[1]}" if self.shard else ""
        parts = [f"planned {len(self.planned)} (already {len(self.plan_skipped)})"]
        if "render" in self.stages:
            n = len(self.rendered)
            rate = 60.0 * n / self.seconds if self.seconds > 0 and n else 0.0
            parts.append(f"rendered {n} (already {len(self.render_skipped)}; {rate:.1f} frames/min)")
        parts.append(f"failed {len(self.failed)}")
        lib = ""
        if self.library:
            lib = f"; grasp library: {self.library.get('synthesised', 0)} object(s) synthesised"
        if self.skipped_sources:
            lib += f"; unusable sources skipped: {len(self.skipped_sources)} (" + "; ".join(
                f"{os.path.basename(s)} in {d['frames']} frame(s): {d['error']}"
                for s, d in sorted(self.skipped_sources.items())) + ")"
        return (f"ray {self.address} ({self.cluster_cpus:g} CPUs): " + ", ".join(parts)
                + f" of {self.n_frames} frames{sh} in {self.seconds:.1f} s{lib} -> {self.out_dir}")


def probe(address: str, timeout: float = 5.0) -> None:
    """Fail fast with a clear error when a ``HOST:PORT`` / ``ray://HOST:PORT`` address does not answer
    (``ray.init`` itself waits minutes for an absent head)."""
    import socket

    if address in (LOCAL, "auto"):
        return
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise InputError(f"--ray {address!r}: expected local, auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise InputError(f"--ray {address}: no Ray head answers there ({e.strerror or e}); start one with "
                         f"`ray start --head` or use --ray local") from None


def connect(address: str, num_cpus: int | None = None):
    """``ray.init`` for ``--ray ADDRESS``: ``local`` starts a Ray instance on this machine (``num_cpus``;
    default all cores), ``auto`` joins the cluster this machine belongs to (``ray start``), anything else
    is a cluster address (``HOST:PORT`` of the head, or ``ray://HOST:10001``). Returns the module."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray: Ray is not installed in this environment (the project's `make venv` installs "
                         "the pinned version; or pip install -c constraints.txt 'ray')") from None
    kw = dict(include_dashboard=False, log_to_driver=True, configure_logging=False)
    try:
        if address == LOCAL:
            ray.init(num_cpus=num_cpus, **kw)
        else:
            ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise InputError(f"--ray {address}: cannot connect to a Ray cluster ({type(e).__name__}: {e})") from None
    return ray


def run(job_path, out_dir, address: str = LOCAL, shard=None, stages=("plan", "render"), device: str = "auto",
        cpus_per_task: int = 1, blender: str | None = None, grasp_cache=None, progress: bool = True,
        max_retries: int = 3, num_cpus: int | None = None, gpus_per_task: float | None = None) -> RayReport:
    """Plan (and render) the frames of ``job_path`` (those of ``shard``) into ``out_dir`` on Ray."""
    from hoi_core.scene.job import load_job
    from hoi_core.scene.plan import (_install_job, _keep_folder_planner, _remove_leftovers, count_skipped_sources,
                                     frame_is_planned, parse_shard, shard_frames, write_plan_index)

    t0 = time.perf_counter()
    job_path, out_dir = os.fspath(job_path), os.path.abspath(os.fspath(out_dir))
    job = load_job(job_path)
    shard = parse_shard(shard)
    if cpus_per_task < 1:
        raise InputError(f"--cpus-per-task {cpus_per_task}: must be at least 1")
    if max_retries < 0:
        raise InputError(f"--max-retries {max_retries}: must be >= 0")
    rendering = "render" in stages
    if gpus_per_task is None:
        gpus_per_task = 1.0 if rendering and device == "gpu" else 0.0
    if not (math.isfinite(gpus_per_task) and 0 <= gpus_per_task <= 64):
        raise InputError(f"--gpus-per-task {gpus_per_task}: must be a number of GPUs >= 0")
    if gpus_per_task > 1 and gpus_per_task != int(gpus_per_task):
        raise InputError(f"--gpus-per-task {gpus_per_task}: above 1, a whole number (Ray's rule)")
    probe(address)
    if num_cpus is not None and address != LOCAL:
        raise InputError("--ray-cpus sizes a local Ray instance (--ray local); a cluster has the CPUs "
                         "its nodes were started with")
    created = not os.path.exists(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    _install_job(job_path, out_dir)
    job = _keep_folder_planner(job, out_dir)
    cache = None
    if job.settings.grasp_library:
        cache = os.path.abspath(os.fspath(grasp_cache) if grasp_cache is not None
                                else os.path.join(out_dir, "grasps"))
    rep = RayReport(out_dir=out_dir, n_frames=job.frames, shard=shard, address=address, stages=tuple(stages))
    _remove_leftovers(job, out_dir, shard)
    todo = []
    indexed = indexed_ids(out_dir) if rendering else set()
    for i in shard_frames(job.frames, shard):
        fid = job.frame_id(i)
        if not frame_is_planned(out_dir, fid):
            todo.append(i)
        elif rendering and not is_rendered(out_dir, fid, indexed):
            todo.append(i)   # planned already: its task says so (counted once, from the result)
        else:
            rep.plan_skipped.append(fid)
            if rendering:
                rep.render_skipped.append(fid)
    if not todo:   # nothing to do: no cluster needed
        write_plan_index(job, out_dir)
        rep.seconds = time.perf_counter() - t0
        return rep
    try:
        ray = connect(address, num_cpus)
        try:
            _check_feasible(ray, cpus_per_task if rendering else 1, gpus_per_task if rendering else 0)
        except InputError:
            ray.shutdown()
            raise
    except InputError:
        if created:   # leave no folder behind that holds only job.toml
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    try:
        rep.cluster_cpus = float(ray.cluster_resources().get("CPU", 0.0))
        task = ray.remote(frame_task).options(
            num_cpus=cpus_per_task if rendering else 1, num_gpus=gpus_per_task if rendering else 0,
            max_retries=max_retries, retry_exceptions=False, name="hoi-frame")
        job_ref = ray.put(job)
        with open(os.path.join(out_dir, "job.toml"), "rb") as f:
            toml_ref = ray.put(f.read())
        refs = {task.remote(job_ref, out_dir, i, cache, rendering, device, cpus_per_task, blender, toml_ref):
                job.frame_id(i) for i in todo}
        bar = _bar(progress, len(refs), len(shard_frames(job.frames, shard)) - len(todo), rendering)
        try:
            while refs:
                ready = ray.wait(list(refs), num_returns=1, timeout=1.0)[0]
                for ref in ready:
                    fid = refs.pop(ref)
                    try:
                        res = ray.get(ref)
                    except Exception as e:  # the task raised, or its worker died more than max_retries times
                        last = str(e).strip().splitlines()
                        res = {"id": fid, "error": f"{type(e).__name__}: {last[-1] if last else ''}",
                               "stage": "task"}
                    if res.get("planned"):
                        rep.planned.append(fid)
                    elif "planned" in res:
                        rep.plan_skipped.append(fid)
                    count_skipped_sources(rep.skipped_sources, res.get("skipped_sources") or [])
                    for k, v in (res.get("library") or {}).items():
                        if isinstance(v, (int, float)):
                            rep.library[k] = rep.library.get(k, 0) + v
                    if res.get("error"):
                        stage = res.get("stage", "plan")
                        rep.failed.append((fid, stage, res["error"]))
                        print(f"{stage}: frame {fid} failed: {res['error']}", file=sys.stderr, flush=True)
                    elif rendering:
                        (rep.rendered if res.get("rendered") else rep.render_skipped).append(fid)
                    if bar is not None:
                        bar.set_postfix(planned=len(rep.planned), rendered=len(rep.rendered), failed=len(rep.failed))
                        bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    finally:
        write_plan_index(job, out_dir)
        ray.shutdown()
        rep.seconds = time.perf_counter() - t0
    return rep


class _LineBar:
    """``HOI_PROGRESS=json``: the progress bar's updates as machine-readable lines."""

    def __init__(self, total: int):
        self.total, self.n, self.post = total, 0, {}

    def set_postfix(self, **kw):
        self.post = kw

    def update(self, n: int):
        from hoi_core import progress as progress_lines

        self.n += n
        progress_lines.emit("ray", self.n, self.total, **self.post)

    def close(self):
        pass


def _check_feasible(ray, cpus: float, gpus: float) -> None:
    """A task no node can hold would wait for ever: say so instead."""
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    if not any(r.get("CPU", 0) >= cpus and r.get("GPU", 0) >= gpus for r in nodes):
        most = max(((r.get("CPU", 0), r.get("GPU", 0)) for r in nodes), default=(0, 0))
        raise InputError(f"--ray: no node of the cluster has {cpus:g} CPU(s) and {gpus:g} GPU(s) for a task "
                         f"(the largest has {most[0]:g} CPUs, {most[1]:g} GPUs); lower --cpus-per-task, or "
                         "--gpus-per-task / --device gpu need GPU nodes")


def _bar(enabled: bool, total: int, initial: int, rendering: bool):
    from hoi_core import progress as progress_lines

    if progress_lines.enabled():
        progress_lines.emit("ray", 0, total, already=initial)
        return _LineBar(total)
    if not enabled:
        return None
    if initial:
        print(f"ray: {initial} frame(s) already {'rendered' if rendering else 'planned'}", file=sys.stderr)
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="frame", desc="ray " + ("plan+render" if rendering else "plan"),
                dynamic_ncols=True, file=sys.stderr)
