"""Scaling of planning + rendering on one machine: local processes vs Ray workers, same job, same seed.

    .venv/bin/python bench/ray_render.py [--frames 8] [--size 128] [--cameras 4] [--samples 8] [--repeats 1]

Runs the same job (a warm grasp library, made first and not timed, as in a long job where every object's
entry exists) four ways, each into a fresh folder, and checks that all four datasets are byte-identical:

- ``hoi render --threads 1``: one local process, one Cycles thread (the 1-worker baseline)
- ``hoi render --shard i/2 --threads 1``: two local processes at once (the pre-Ray way)
- ``hoi render --ray local --ray-cpus 1``: Ray, one worker
- ``hoi render --ray local --ray-cpus 2``: Ray, two workers (one task per frame, 1 CPU each)

Prints a markdown table: wall seconds (median over repeats), frames/min and the speed-up over the
1-worker local run. The per-frame times feed the 20 000-frame extrapolation in docs/scale.md.
"""
from __future__ import annotations

import argparse
import filecmp
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

JOB = """
[job]
name = "bench_ray"
frames = {frames}
seed = 3

[render]
width = {size}
height = {size}
samples = {samples}
denoise = false

[scene]
views = {views}
clutter = [0, 2]

[objects]
categories = ["can", "bottle"]
distractors = ["box", "ball"]
pool = 2

[splits]
train = 1.0
val = 0.0
test = 0.0

[grasp]
fast = true
library_size = 2
attempts = 1
"""


def _hoi(*args) -> None:
    r = subprocess.run([sys.executable, "-m", "hoi_core", *map(str, args)], cwd=REPO, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"hoi {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")


def _files(root):
    out = {}
    for sub in ("frames", "plan"):
        for d, _dirs, names in os.walk(os.path.join(root, sub)):
            for n in names:
                p = os.path.join(d, n)
                out[os.path.relpath(p, root)] = p
    return out


def _same(a, b) -> bool:
    fa, fb = _files(a), _files(b)
    return sorted(fa) == sorted(fb) and all(filecmp.cmp(fa[k], fb[k], shallow=False) for k in fa)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--cameras", dest="views", type=int, default=4, help="cameras per frame")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="bench_ray_")
    try:
        job = os.path.join(tmp, "job.toml")
        with open(job, "w") as f:
            f.write(JOB.format(frames=a.frames, size=a.size, samples=a.samples, views=a.views))
        cache = os.path.join(tmp, "grasps")
        _hoi("plan", job, "--out", os.path.join(tmp, "warm"), "--grasp-cache", cache, "--no-progress")
        common = ["--grasp-cache", cache, "--no-progress"]

        def local1(out):
            _hoi("render", job, "--out", out, "--threads", "1", *common)

        def local2(out):
            ps = [subprocess.Popen([sys.executable, "-m", "hoi_core", "render", job, "--out", out, "--shard",
                                    f"{i}/2", "--threads", "1", *common], cwd=REPO, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True) for i in range(2)]
            for p in ps:
                _out, err = p.communicate()
                if p.returncode:
                    raise SystemExit(f"shard failed:\n{err[-3000:]}")

        def ray(n):
            return lambda out: _hoi("render", job, "--out", out, "--ray", "local", "--ray-cpus", n, *common)

        ways = [("local, 1 process", local1, 1), ("local, 2 shard processes", local2, 2),
                ("Ray, 1 worker", ray(1), 1), ("Ray, 2 workers", ray(2), 2)]
        rows, first = [], None
        for name, fn, workers in ways:
            times = []
            for r in range(a.repeats):
                out = os.path.join(tmp, f"{name.replace(' ', '_').replace(',', '')}_{r}")
                t0 = time.perf_counter()
                fn(out)
                times.append(time.perf_counter() - t0)
                if first is None:
                    first = out
                elif not _same(first, out):
                    raise SystemExit(f"{name}: dataset differs from the 1-process run")
                if r:
                    shutil.rmtree(out)
            rows.append((name, workers, statistics.median(times)))
        base = rows[0][2]
        print(f"job: {a.frames} frames, {a.views} views of {a.size}x{a.size}, {a.samples} samples; warm grasp "
              f"library; {os.cpu_count()} logical CPUs; median of {a.repeats}; all datasets byte-identical\n")
        print("| run | workers | wall s | frames/min | speed-up |")
        print("|---|---|---|---|---|")
        for name, w, t in rows:
            print(f"| {name} | {w} | {t:.1f} | {60 * a.frames / t:.1f} | {base / t:.2f}x |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
