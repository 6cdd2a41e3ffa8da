"""Bench: data-parallel training throughput — 1 process vs N processes (torchrun, Gloo on the CPU).

The same small training job (``hoi train ae`` and/or ``hoi train svho``, tiny config, the same global
``--batch``) runs as one plain process (no ``--ddp``; 1 thread, and ``--workers`` threads) and as
``torchrun --nproc_per_node N ... --ddp`` with one thread per process. Throughput is measured from
``log.jsonl`` between the first and the last logged step (the first ``--log-every`` steps — start-up,
first allocations — are left out); printed as a markdown table of medians over ``--repeats`` runs.
Process start-up (torch import, the process group) is not in the samples/s; it is in the median wall
time column.

    .venv/bin/python bench/ddp.py [--dataset DIR] [--jobs ae,svho] [--steps 40] [--batch 16] [--repeats 3]

Without ``--dataset`` it builds the analytic test dataset of ``tests/train/conftest.py`` (4 frames,
32³ TSDFs, 4 views each) in a temporary folder. The machine is shared: compare rows of one run.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def steady_samples_per_s(run: Path, batch: int) -> float:
    """Samples/s between the first and the last log line. Each line's cumulative rate gives its time
    since the start exactly (``elapsed_s`` is rounded): t = steps · batch / rate."""
    recs = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]
    recs = [r for r in recs if "samples_per_s" in r]
    if len(recs) < 2:
        raise SystemExit(f"{run}: need at least two log lines (raise --steps or lower --log-every)")
    t = [r["step"] * batch / r["samples_per_s"] for r in (recs[0], recs[-1])]
    return (recs[-1]["step"] - recs[0]["step"]) * batch / (t[1] - t[0])


def job_args(job: str, dataset: Path, aes: dict, steps: int, batch: int, log_every: int) -> list[str]:
    common = ["--dataset", str(dataset), "--config", "tiny", "--steps", str(steps), "--batch", str(batch),
              "--split", "all", "--log-every", str(log_every), "--ckpt-every", str(steps), "--device", "cpu",
              "--quiet"]
    if job == "ae":
        return ["train", "ae", "--part", "object", *common]
    return ["train", "svho", "--ae-hand", str(aes["hand"]), "--ae-object", str(aes["object"]), *common]


def run_once(argv: list[str], out: Path, workers: int, threads: int, ddp: bool) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR",
                                                             "MASTER_PORT")}
    env["OMP_NUM_THREADS"] = str(threads)
    if ddp:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(workers),
               "--master_addr", "127.0.0.1", "--master_port", str(free_port()), "-m", "hoi_core", *argv, "--ddp"]
    else:
        cmd = [sys.executable, "-m", "hoi_core", *argv]
    cmd += ["--threads", str(threads), "--out", str(out)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", help="rendered dataset with frames/*/sdf_32.npz (default: build the analytic one)")
    ap.add_argument("--jobs", default="ae,svho", help="comma-separated: ae, svho (default both)")
    ap.add_argument("--workers", type=int, default=2, help="processes of the data-parallel run (default 2)")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--batch", type=int, default=16, help="global batch (default 16)")
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    jobs = [j.strip() for j in args.jobs.split(",") if j.strip()]
    if not set(jobs) <= {"ae", "svho"}:
        ap.error("--jobs: choose from ae, svho")
    if args.batch % args.workers:
        ap.error(f"--batch {args.batch} must be divisible by --workers {args.workers}")

    tmp = Path(tempfile.mkdtemp(prefix="hoi-bench-ddp-"))
    dataset = Path(args.dataset) if args.dataset else None
    if dataset is None:
        sys.path.insert(0, str(ROOT / "tests" / "train"))
        from conftest import make_dataset  # the analytic dataset of the trainer tests
        dataset = make_dataset(tmp / "dataset")
    aes = {}
    if "svho" in jobs:          # two small autoencoders to make the SVHO targets
        from hoi_core.train.ae import train_ae
        for part in ("hand", "object"):
            aes[part] = train_ae(dataset, part, tmp / f"ae_{part}", preset="tiny", steps=10, batch=4, split="all",
                                 device="cpu", quiet=True)["checkpoint"]

    import torch
    print(f"# {os.cpu_count()} CPU cores, torch {torch.__version__}; global batch {args.batch}, {args.steps} steps "
          f"(samples/s from step {args.log_every} to {args.steps}), medians of {args.repeats}\n")
    print("| job | workers | threads / process | samples/s | speed-up | wall s (incl. start-up) |")
    print("|---|---:|---:|---:|---:|---:|")
    configs = [(1, 1, False), (1, args.workers, False), (args.workers, 1, True)]
    n = 0
    for job in jobs:
        a = job_args(job, dataset, aes, args.steps, args.batch, args.log_every)
        base = None
        for workers, threads, ddp in configs:
            rates, walls = [], []
            for _ in range(args.repeats):
                n += 1
                out = tmp / f"run{n}"
                walls.append(run_once(a, out, workers, threads, ddp))
                rates.append(steady_samples_per_s(out, args.batch))
            rate = statistics.median(rates)
            base = base or rate
            label = f"{workers} (torchrun --ddp, gloo)" if ddp else "1 (plain)"
            print(f"| {job} | {label} | {threads} | {rate:.1f} | {rate / base:.2f}× | {statistics.median(walls):.1f} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
