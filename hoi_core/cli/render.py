"""``hoi render JOB.toml --out DIR [--shard i/n]``: plan the job (hoi plan) then render it.

Rendering runs in a child process, ``python -m render_jobs DIR`` (or ``BLENDER -b -P
render_jobs/run.py -- DIR`` with ``--blender``), so the dataset is byte-identical to rendering a
planned folder by hand, and bpy never loads into this process.
"""
from __future__ import annotations

import os
import subprocess
import sys


def register(sub) -> None:
    p = sub.add_parser("render", help="plan and render a dataset job (RGB, masks, depth, normals, annotations)",
                       description="Plan the job into DIR (like `hoi plan`), then render every planned frame "
                                   "that is not complete yet into DIR/frames/ (like `python -m render_jobs DIR`). "
                                   "Resumes after a kill; see docs/rendering.md and docs/dataset-format.md.")
    p.add_argument("job", help="job TOML file (e.g. render_jobs/jobs/demo.toml)")
    p.add_argument("--out", required=True, help="output folder (the dataset)")
    p.add_argument("--shard", default=None, metavar="i/n", help="plan and render only frames with index %% n == i")
    p.add_argument("--grasp-cache", default=None, metavar="DIR",
                   help="grasp library folder for planning (default DIR/grasps); shards and jobs may share one")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "gpu"),
                   help="Cycles device (auto: a GPU when Cycles finds one)")
    p.add_argument("--threads", type=int, default=None, help="Cycles CPU threads (default: all cores)")
    p.add_argument("--blender", default=None, metavar="PATH",
                   help="render with this Blender executable (>= 4.2) instead of the bpy module")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    from hoi_core.cli import jsonout
    from hoi_core.cli.plan import add_ray_arguments
    add_ray_arguments(p, render=True)
    jsonout.add(p)
    p.set_defaults(func=run)


def render_command(out: str, shard=None, device="auto", threads=None, blender=None, progress=True,
                   frames=None) -> list[str]:
    """The renderer's command line (``python -m render_jobs`` or ``BLENDER -b -P render_jobs/run.py``);
    ``frames``: only these frame ids."""
    args = [os.path.abspath(out), "--device", device]
    if shard:
        args += ["--shard", f"{shard[0]}/{shard[1]}"]
    if frames:
        args += ["--frames", ",".join(frames)]
    if threads:
        args += ["--threads", str(threads)]
    if not progress:
        args.append("--no-progress")
    if blender:
        run_py = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                              "render_jobs", "run.py")
        return [blender, "-b", "--python-exit-code", "1", "-P", run_py, "--", *args]
    return [sys.executable, "-m", "render_jobs", *args]


def run(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.scene.plan import parse_shard, plan_job

    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads: must be >= 1, got {args.threads}")
    if args.blender and not os.path.isfile(args.blender):
        raise InputError(f"--blender: no such executable {args.blender!r}")
    if args.ray:
        from hoi_core.cli.plan import run_ray
        if args.threads is not None:
            raise InputError("--threads: with --ray a render task uses --cpus-per-task threads")
        return run_ray(args, ("plan", "render"))
    if args.ray_cpus is not None or args.cpus_per_task != 1 or args.gpus_per_task is not None:
        raise InputError("--ray-cpus, --cpus-per-task and --gpus-per-task: only with --ray")
    shard = parse_shard(args.shard)
    rep = plan_job(args.job, args.out, shard=shard, progress=not args.no_progress, grasp_cache=args.grasp_cache)
    for fid, err in rep.failed:
        print(f"plan: frame {fid} failed: {err}", file=sys.stderr)
    if not args.json:
        print(rep.summary(), file=sys.stderr)
    cmd = render_command(args.out, shard, args.device, args.threads, args.blender, not args.no_progress)
    if not args.json:
        rc = subprocess.call(cmd)
    else:   # the renderer's own summary line (stdout) goes into the one JSON object
        from hoi_core.cli.jsonout import last_object
        p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
        rc, render = p.returncode, last_object(p.stdout)
    if rc == 2:
        raise InputError(f"rendering {args.out} failed (see the error above)")
    if args.json:
        from hoi_core.cli import jsonout
        from hoi_core.cli.plan import plan_summary
        jsonout.emit(args, {"plan": plan_summary(rep), "render": render})
    return 1 if (rc or rep.failed) else 0
