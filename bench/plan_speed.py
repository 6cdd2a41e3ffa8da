"""Planning speed per frame: today's planner (a grasp synthesised for every frame's new object)
against the grasp library (per-object libraries from a per-job object pool), cold and warm, beside
the render time of the same kind of frame.

The job is ``--job`` (default render_jobs/jobs/estimate_cpu.toml: 8 views at 256², ObMan
categories, clutter 0-3) cut to its first ``--frames`` frames. Modes, each in its own process:

- ``today``: ``[grasp].library = false``, ``[objects].pool = 0`` — the planner as it was;
- ``cold``: ``[grasp].library = true`` with the pool size the *full* job gets from ``pool = "auto"``
  (so these frames are the full job's first frames), an empty grasp cache;
- ``warm``: the same job into a new folder with the cache ``cold`` filled.

Each frame is timed around ``plan_frame`` (sampling, grasp, posing, mesh writing), the way
``plan_job`` calls it; "process s" adds imports and one-off set-up (hand simulation pieces). The
cold and warm plans are compared byte for byte (plan.json, scene.json, meshes).

Render seconds per frame: the median ``seconds`` of ``data/estimate_cpu/index.jsonl`` when that
folder exists (the estimate_cpu job, 8 views at 256², 16 spp, rendered on this machine by 2 shards
at once while other work ran), and the quiet-machine figures of docs/rendering.md (8 views at 256²,
16 spp + OIDN, every ground-truth pass: 6.49 s wall and 8 x 1.551 = 12.4 CPU s per frame). Planning
runs on one core; CPU seconds compare the work whatever the load.

"projected" rows: cold synthesis seconds per library entry x the expected number of distinct pool
objects of the *full* job (sum over sources of P (1 - (1 - 1/P)^(frames/sources))) / its frames,
plus the warm seconds per frame — what a whole job costs per frame once its libraries are made.

    .venv/bin/python bench/plan_speed.py [--frames 8] [--job JOB.toml] [--modes today,cold,warm] [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

QUIET_RENDER_S = 6.49  # docs/rendering.md, Throughput: 8 views at 256², 16 spp + OIDN, every GT pass, quiet machine
QUIET_RENDER_CPU_S = 8 * 1.551  # the same table: 1.551 CPU s per view with every GT pass


def _toml(doc: dict) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    out = []
    for sect, table in doc.items():
        out.append(f"[{sect}]")
        out += [f"{k} = {val(v)}" for k, v in table.items()]
        out.append("")
    return "\n".join(out)


def worker(job_path: str, out: str, cache: str | None, result: str) -> None:
    t_start = time.perf_counter()
    from hoi_core.scene.job import load_job
    from hoi_core.scene.plan import _install_job, plan_frame, write_plan_index

    job = load_job(job_path)
    os.makedirs(out, exist_ok=True)
    _install_job(job_path, out)
    library = None
    if job.settings.grasp_library:
        from hoi_core.grasp.library import GraspLibrary

        library = GraspLibrary(cache)
    frames = []
    for i in range(job.frames):
        t, c = time.perf_counter(), time.process_time()
        try:
            spec = plan_frame(job, i, out, library)
            err = None
        except Exception as e:  # noqa: BLE001 - counted like plan_job does
            spec, err = None, f"{type(e).__name__}: {e}"
        dt, dc = time.perf_counter() - t, time.process_time() - c
        m = (spec or {}).get("meta", {})
        frames.append({"index": i, "seconds": dt, "cpu_seconds": dc, "error": err,
                       "object": (spec or {}).get("object", {}).get("id"),
                       "passes_goals": m.get("grasp_quality", {}).get("passes_goals"),
                       "library": m.get("grasp_library")})
        print(f"  frame {i}: {dt:6.1f} s ({dc:5.1f} CPU s)  {frames[-1]['object']}  {err or ''}", flush=True)
    write_plan_index(job, out)
    res = {"frames": frames, "process_s": time.perf_counter() - t_start, "process_cpu_s": time.process_time(),
           "library": dict(library.stats) if library is not None else None,
           "pool": job.settings.object_pool, "n_sources": len(job.settings.categories) + len(job.settings.mesh_files)}
    Path(result).write_text(json.dumps(res))


def _same_plans(a: Path, b: Path) -> tuple[bool, int]:
    n, same = 0, True
    for p in sorted(a.rglob("*")):
        rel = p.relative_to(a)
        if p.is_dir() or rel.parts[0] not in ("plan", "plan.json", "textures"):
            continue
        n += 1
        q = b / rel
        if not q.is_file() or q.read_bytes() != p.read_bytes():
            same = False
    return same, n


def _render_seconds() -> float | None:
    p = ROOT / "data" / "estimate_cpu" / "index.jsonl"
    if not p.is_file():
        return None
    from hoi_core.data import format as fmt

    s = [e["seconds"] for e in fmt.read_index(p) if isinstance(e.get("seconds"), (int, float))]
    return statistics.median(s) if s else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--job", default=str(ROOT / "render_jobs" / "jobs" / "estimate_cpu.toml"))
    ap.add_argument("--modes", default="today,cold,warm")
    ap.add_argument("--keep", default=None, help="keep the planned folders here")
    ap.add_argument("--worker", nargs=4, metavar=("JOB", "OUT", "CACHE", "RESULT"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        job, out, cache, result = a.worker
        worker(job, out, None if cache == "-" else cache, result)
        return 0

    from hoi_core.scene.job import auto_pool, load_job

    full = load_job(a.job)
    doc = tomllib.loads(Path(a.job).read_text())
    n_src = len(set(full.settings.categories) | set(full.test_categories)) + len(full.settings.mesh_files)
    pool = full.settings.object_pool
    doc["job"]["frames"] = int(a.frames)
    doc["job"]["name"] = f"{doc['job'].get('name', 'job')}_bench"
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="plan_speed."))
    root.mkdir(parents=True, exist_ok=True)
    jobs = {}
    for mode in ("today", "library"):
        d = json.loads(json.dumps(doc))
        d.setdefault("grasp", {})["library"] = mode == "library"
        d.setdefault("objects", {})["pool"] = 0 if mode == "today" else pool
        jp = root / f"{mode}.toml"
        jp.write_text(_toml(d))
        jobs[mode] = jp
    cache = root / "grasps"
    if cache.exists():
        shutil.rmtree(cache)
    load0 = os.getloadavg()
    print(f"job {a.job}: first {a.frames} of {full.frames} frames, {full.settings.views} views at "
          f"{full.settings.width}x{full.settings.height}; pool {pool} objects per category (auto for the "
          f"full job: {auto_pool(full.frames, n_src)}), {n_src} sources; folders in {root}")
    results = {}
    for mode in [m.strip() for m in a.modes.split(",") if m.strip()]:
        out = root / mode
        if out.exists():
            shutil.rmtree(out)
        jp = jobs["today" if mode == "today" else "library"]
        res = root / f"{mode}.json"
        print(f"{mode}:", flush=True)
        subprocess.run([sys.executable, __file__, "--worker", str(jp), str(out),
                        "-" if mode == "today" else str(cache), str(res)], check=True)
        results[mode] = json.loads(res.read_text())
    load1 = os.getloadavg()

    render = _render_seconds()
    print()
    print(f"{'mode':<20}{'frames':>7}{'failed':>7}{'median s':>10}{'mean s':>8}{'median CPU s':>14}"
          f"{'mean CPU s':>12}{'process s':>11}{'today/mode':>12}")
    rows = {}
    for mode, r in results.items():
        ok = [f for f in r["frames"] if not f["error"]]
        w = [f["seconds"] for f in ok]
        c = [f["cpu_seconds"] for f in ok]
        rows[mode] = {"med": statistics.median(w), "mean": statistics.mean(w),
                      "cmed": statistics.median(c), "cmean": statistics.mean(c)} if ok else None
    base = rows.get("today")
    for mode, r in results.items():
        x = rows[mode]
        if x is None:
            print(f"{mode:<20}{len(r['frames']):>7}{len(r['frames']):>7}")
            continue
        ratio = f"{base['med'] / x['med']:.1f}x" if base else "-"
        print(f"{mode:<20}{len(r['frames']):>7}{sum(bool(f['error']) for f in r['frames']):>7}{x['med']:>10.2f}"
              f"{x['mean']:>8.2f}{x['cmed']:>14.2f}{x['cmean']:>12.2f}{r['process_s']:>11.1f}{ratio:>12}")
    if "cold" in results and "warm" in results and results["cold"]["library"] and rows.get("warm"):
        lib = results["cold"]["library"]
        n_ent = max(lib["synthesised"], 1)
        cold_ok = [f for f in results["cold"]["frames"] if not f["error"]]
        warm_by = {f["index"]: f for f in results["warm"]["frames"] if not f["error"]}
        # a cold frame = synthesis of its entry (if new) + the warm work of the frame
        synth_w = sum(f["seconds"] - warm_by[f["index"]]["seconds"] for f in cold_ok if f["index"] in warm_by)
        synth_c = sum(f["cpu_seconds"] - warm_by[f["index"]]["cpu_seconds"] for f in cold_ok if f["index"] in warm_by)
        per_src = full.frames / max(n_src, 1)
        distinct = n_src * pool * (1 - (1 - 1 / pool) ** per_src) if pool else full.frames
        pw = synth_w / n_ent * distinct / full.frames + rows["warm"]["mean"]
        pc = synth_c / n_ent * distinct / full.frames + rows["warm"]["cmean"]
        ratio = f"{base['mean'] / pw:.1f}x" if base else "-"
        print(f"{'projected full job':<20}{full.frames:>7}{'':>7}{'':>10}{pw:>8.2f}{'':>14}{pc:>12.2f}{'':>11}{ratio:>12}")
        print(f"  projected = {synth_w / n_ent:.1f} s ({synth_c / n_ent:.1f} CPU s) of synthesis per library entry "
              f"(cold minus warm, {lib['synthesised']} entries) x {distinct:.0f} expected distinct objects / "
              f"{full.frames} frames + the warm mean; 'today/mode' of this row compares means")
        same, n = _same_plans(root / "cold", root / "warm")
        print(f"cold and warm plans byte-identical: {'yes' if same else 'NO'} ({n} files)")
        libs = [f["library"] for f in results["warm"]["frames"] if f.get("library")]
        if libs:
            print(f"jittered grasps accepted in {sum(x['jitter'] > 0 for x in libs)}/{len(libs)} frames "
                  f"(perturbations tried per frame: {[x['jitter_tries'] for x in libs]}); library gate "
                  f"{[x['gate'] for x in libs]}")
    print(f"render per frame (8 views, 256², 16 spp): {QUIET_RENDER_S:.2f} s wall, {QUIET_RENDER_CPU_S:.1f} CPU s on a "
          f"quiet machine (docs/rendering.md)", end="")
    print(f"; {render:.1f} s wall median of data/estimate_cpu/index.jsonl (this machine, 2 render shards at once "
          f"beside other work)" if render else "")
    for mode, x in rows.items():
        if x:
            print(f"  {mode}: plan/render = {x['mean'] / QUIET_RENDER_S:.2f} (mean wall, vs quiet wall), "
                  f"{x['cmean'] / QUIET_RENDER_CPU_S:.2f} (mean CPU, vs quiet CPU)"
                  + (f", {x['mean'] / render:.2f} (mean wall, vs index.jsonl)" if render else ""))
    print(f"load average (1/5/15 min) at start {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, at end "
          f"{load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on {os.cpu_count()} CPUs")
    if not a.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
