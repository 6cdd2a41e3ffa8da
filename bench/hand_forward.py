"""Hand forward time on CPU: ours (HandModel.builtin) vs a manopth-style dense LBS layer.

The baseline is written here after manopth's algorithm (not its code): per-joint 4x4 matrices
built one joint at a time with concatenations, the full (B,4,4,16) x (16,V) blend into per-vertex
4x4 matrices, homogeneous rest vertices; same arrays, same vertex count, same outputs.

    .venv/bin/python bench/hand_forward.py [--reps 7]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from hoi_core.hand import HandModel, limits  # noqa: E402
from hoi_core.hand.model import rodrigues  # noqa: E402


class DenseLBS(torch.nn.Module):
    """manopth-style layer: joint-by-joint 4x4 chain, dense 4x4 blend per vertex."""

    def __init__(self, m: HandModel):
        super().__init__()
        self.template, self.shapedirs = m.template, m.shapedirs
        self.jt, self.jsd, self.weights = m.joints_template, m.joint_shapedirs, m.weights
        self.parents = m.parents.tolist()
        self.tips = torch.as_tensor(m.tips)
        self.kp = m._kp

    def forward(self, go, hp, be, tr):
        B, V = go.shape[0], self.template.shape[0]
        v = self.template + (be @ self.shapedirs).view(B, V, 3)
        J = self.jt + (be @ self.jsd).view(B, 16, 3)
        R = rodrigues(torch.cat([go, hp], 1).view(B, 16, 3))
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=v.dtype).view(1, 1, 4).repeat(B, 1, 1)

        def mat(Rj, t):
            return torch.cat([torch.cat([Rj, t[..., None]], 2), bottom], 1)
        G = [mat(R[:, 0], J[:, 0])]
        for j in range(1, 16):
            p = self.parents[j]
            G.append(torch.matmul(G[p], mat(R[:, j], J[:, j] - J[:, p])))
        G = torch.stack(G, 1)  # (B,16,4,4)
        Jh = torch.cat([J, torch.zeros(B, 16, 1, dtype=v.dtype)], 2)
        tmp = torch.matmul(G, Jh[..., None])  # (B,16,4,1)
        G2 = G - torch.cat([torch.zeros(B, 16, 4, 3, dtype=v.dtype), tmp], 3)
        T = torch.matmul(G2.permute(0, 2, 3, 1), self.weights.T)  # (B,4,4,V)
        vh = torch.cat([v.transpose(2, 1), torch.ones(B, 1, V, dtype=v.dtype)], 1)  # (B,4,V)
        verts = (T * vh[:, None]).sum(2)[:, :3].transpose(2, 1) + tr[:, None]
        joints16 = G[:, :, :3, 3] + tr[:, None]
        joints = torch.cat([joints16, verts[:, self.tips]], 1)[:, self.kp]
        return verts, joints


def timeit(fn, reps):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args(argv)
    m = HandModel.builtin()
    base = DenseLBS(m)
    rows = []
    for B in (1, 1024):
        rng = np.random.default_rng(0)
        go = torch.tensor(rng.normal(size=(B, 3)), dtype=torch.float32)
        hp = torch.tensor(limits.sample_pose(rng, B), dtype=torch.float32)
        be = torch.tensor(rng.normal(size=(B, 10)), dtype=torch.float32)
        tr = torch.zeros(B, 3)
        with torch.no_grad():
            out = m(go, hp, be, tr)
            v, j = base(go, hp, be, tr)
            err = max(float((out.vertices - v).abs().max()), float((out.joints - j).abs().max()))
            reps = args.reps if B == 1 else max(3, args.reps // 2)
            t_ours = timeit(lambda: m(go, hp, be, tr), reps * (20 if B == 1 else 1))
            t_base = timeit(lambda: base(go, hp, be, tr), reps * (20 if B == 1 else 1))
        rows.append((B, t_ours, t_base, err))
    print(f"hand forward, CPU, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"V={m.num_vertices}, float32, median of repeats")
    print("| batch | ours (ms) | manopth-style dense LBS (ms) | speed-up | max |diff| (m) |")
    print("|---:|---:|---:|---:|---:|")
    for B, a, b, e in rows:
        print(f"| {B} | {a * 1e3:.2f} | {b * 1e3:.2f} | {b / a:.2f}x | {e:.1e} |")


if __name__ == "__main__":
    main()
