"""``hoi plan JOB.toml --out DIR [--shard i/n]``: plan a dataset job (scenes only, no rendering)."""
from __future__ import annotations

import sys

from hoi_core.cli import jsonout
from hoi_core.cli.args import positive_int


def register(sub) -> None:
    p = sub.add_parser("plan", help="plan a render job: sample every frame's SceneSpec into DIR/plan/",
                       description="Plan the frames of a job file into DIR (job.toml, plan.json, "
                                   "plan/<id>/scene.json + meshes, textures/). Frames already planned "
                                   "are skipped, so a killed run resumes; a failing frame is logged "
                                   "and counted. See docs/jobs.md.")
    p.add_argument("job", help="job TOML file (e.g. render_jobs/jobs/demo.toml)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--shard", default=None, metavar="i/n",
                   help="plan only frames with index %% n == i (0 <= i < n)")
    p.add_argument("--limit", type=positive_int, default=None, help="plan at most this many new frames")
    p.add_argument("--grasp-cache", default=None, metavar="DIR",
                   help="grasp library folder (default DIR/grasps); shards and jobs may share one")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_ray_arguments(p, render=False)
    jsonout.add(p)
    p.set_defaults(func=run)


def plan_summary(rep) -> dict:
    """``--json`` of a PlanReport."""
    return {"out": rep.out_dir, "frames": rep.n_frames, "shard": list(rep.shard) if rep.shard else None,
            "planned": len(rep.planned), "already_planned": len(rep.skipped),
            "failed": [{"id": f, "error": e} for f, e in rep.failed], "seconds": round(rep.seconds, 3),
            "grasp_cache": rep.grasp_cache, "grasp_library": rep.library,
            "skipped_sources": rep.skipped_sources}


def ray_summary(rep) -> dict:
    """``--json`` of a RayReport."""
    return {"out": rep.out_dir, "frames": rep.n_frames, "shard": list(rep.shard) if rep.shard else None,
            "ray": rep.address, "cluster_cpus": rep.cluster_cpus, "planned": len(rep.planned),
            "already_planned": len(rep.plan_skipped), "rendered": len(rep.rendered),
            "already_rendered": len(rep.render_skipped),
            "failed": [{"id": f, "stage": st, "error": e} for f, st, e in rep.failed],
            "seconds": round(rep.seconds, 3), "grasp_library": rep.library, "skipped_sources": rep.skipped_sources}


def add_ray_arguments(p, render: bool) -> None:
    """``--ray`` and its options (``hoi plan`` and ``hoi render``; docs/scale.md)."""
    from hoi_core.cli.args import non_negative_int

    g = p.add_argument_group("Ray (one task per frame on a cluster; docs/scale.md)")
    g.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on Ray: 'local' (a Ray instance on this machine), 'auto' (the cluster this "
                        "machine joined with `ray start`), or the head's HOST:PORT / ray://HOST:10001")
    g.add_argument("--ray-cpus", type=positive_int, default=None,
                   help="with --ray local: CPUs of the local instance (default: all cores)")
    if render:
        g.add_argument("--cpus-per-task", type=positive_int, default=1,
                       help="CPUs a frame's task reserves (Cycles threads; default 1)")
        g.add_argument("--gpus-per-task", type=float, default=None,
                       help="GPUs a frame's task reserves (default 1 with --device gpu, else 0; 0.5 puts two "
                            "renders on one GPU)")
    g.add_argument("--max-retries", type=non_negative_int, default=3,
                   help="Ray retries of a task whose worker died (default 3); a frame that raises is not retried")


def run_ray(args, stages) -> int:
    """``--ray``: the job on a Ray cluster (hoi_core/scale/ray_jobs.py)."""
    from hoi_core.errors import InputError
    from hoi_core.scale import ray_jobs

    if getattr(args, "limit", None) is not None:
        raise InputError("--limit is for local runs; with --ray use --shard i/n to run part of a job")
    rep = ray_jobs.run(args.job, args.out, address=args.ray, shard=args.shard, stages=stages,
                       device=getattr(args, "device", "auto"), cpus_per_task=getattr(args, "cpus_per_task", 1),
                       gpus_per_task=getattr(args, "gpus_per_task", None),
                       blender=getattr(args, "blender", None), grasp_cache=args.grasp_cache,
                       progress=not args.no_progress, max_retries=args.max_retries, num_cpus=args.ray_cpus)
    if getattr(args, "json", False):
        jsonout.emit(args, ray_summary(rep))
    else:
        print(rep.summary(), file=sys.stderr)
    return 1 if rep.failed else 0


def run(args) -> int:
    import logging

    from hoi_core.errors import InputError
    from hoi_core.scene.plan import plan_job

    if args.limit is not None and args.limit < 0:
        raise InputError(f"--limit: must be >= 0, got {args.limit}")
    if args.ray:
        return run_ray(args, ("plan",))
    if args.ray_cpus is not None:
        raise InputError("--ray-cpus: only with --ray local")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    rep = plan_job(args.job, args.out, shard=args.shard, progress=not args.no_progress, limit=args.limit,
                   grasp_cache=args.grasp_cache)
    if args.json:
        jsonout.emit(args, plan_summary(rep))
    else:
        for fid, err in rep.failed:
            print(f"frame {fid} failed: {err}")
        print(rep.summary())
    return 1 if rep.failed and not rep.planned and not rep.skipped else 0
