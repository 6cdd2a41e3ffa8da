"""Bench: 8-view reconstruction timings — the image-only route stage by stage (``--frame``) beside SVHO;
SVHO to meshes at 64³ and 128³ output, near-surface vs dense decode; training throughput (samples/s) of
the P-VQ-VAE and SVHO trainers — medians.

Image-only route (issue 12 goal: 8 views → hand and object meshes in ≤ 2 s on 2 CPU cores): segment,
keypoints, triangulate, fit, hand depth, hull, resolver, marching cubes, on a real rendered frame given
with ``--frame DIR/frames/000000`` (the shipped models; only rgb.png + camera.json are read), beside
the shipped SVHO model's 8-view reconstruction of the same frame (its own protocol: annotated wrist).

Setup (CPU preset models, 2 threads): a P-VQ-VAE is first fitted for ``--fit-steps`` steps on an analytic
hand-and-object TSDF (a palm box, five finger capsules and a cylinder) so that its decoder produces a real
surface; the index cube decoded is that shape's codes (what a trained classifier predicts). The classifier
timing runs the real SVHO forward on 8 views of 256² images (cropped to 128²); its weights do not change
its cost. Goals (issue 8): ≤ 1 s at 64³ and ≤ 3 s at 128³ for the whole 8-view reconstruction.

    .venv/bin/python bench/reconstruct.py [--fit-steps 150] [--repeats 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def analytic_tsdf(res: int, trunc=0.02):
    from hoi_core.geometry.grid import hand_grid
    p = hand_grid(res).points(flat=True)

    def box(c, h):
        q = np.abs(p - c) - h
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)

    def capsule(a, b, r):
        a, b = np.asarray(a), np.asarray(b)
        t = np.clip(((p - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        return np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1) - r

    hand = box(np.array([0.04, 0.0, 0.0]), np.array([0.04, 0.04, 0.012]))
    for k, y in enumerate((-0.03, -0.01, 0.01, 0.03)):
        hand = np.minimum(hand, capsule([0.08, y, 0], [0.16 - 0.01 * abs(k - 1.5), y, -0.03], 0.008))
    hand = np.minimum(hand, capsule([0.03, 0.045, 0], [0.07, 0.08, -0.03], 0.01))
    q = p - np.array([0.10, 0.0, -0.07])
    obj = np.maximum(np.linalg.norm(q[:, :2], axis=1) - 0.035, np.abs(q[:, 2]) - 0.06)
    f = lambda a: torch.from_numpy(np.clip(a, -trunc, trunc).reshape(res, res, res).astype(np.float32))
    return f(hand), f(obj)


def fit_ae(tsdfs, steps: int, seed=0):
    from hoi_core.models.pvqvae import PVQVAE, sample_queries
    torch.manual_seed(seed)
    ae = PVQVAE("cpu")
    opt = torch.optim.Adam(ae.parameters(), 2e-3)
    g = torch.Generator().manual_seed(seed)
    x = ae.normalise(torch.stack(tsdfs))
    for _ in range(steps):
        pts, gt = sample_queries(x, ae.cfg.n_query, ae.cfg.near_frac, g)
        loss, _, flat = ae.loss(x, pts, gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        ae.quantizer.step_restart(flat.detach(), g)
    ae.canonicalise_empty_code()
    return ae.eval()


def fake_views(n=8, size=256, seed=0):
    from hoi_core.geometry.transforms import look_at_cTw
    from hoi_core.train.datasets import ViewData
    rng = np.random.default_rng(seed)
    views = []
    for i in range(n):
        ang = 2 * np.pi * i / n
        eye = np.array([0.06, 0, -0.03]) + 0.6 * np.array([np.cos(ang), np.sin(ang), 0.3])
        cTw = look_at_cTw(eye, [0.06, 0, -0.03])
        K = np.array([[300.0, 0, size / 2], [0, 300.0, size / 2], [0, 0, 1]])
        img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
        views.append(ViewData(f"{i:02d}", img, K, cTw, size, size, None))
    return views


def timed(fn, repeats):
    ts = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fit-steps", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frame", default=None, help="a rendered 8-view frame for the image-only stage table")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if a.frame:
        image_only_table(a.frame, a.repeats)
    torch.set_grad_enabled(False)

    from hoi_core.infer.reconstruct import decode_part, fuse_indices, predict_views
    from hoi_core.models.svho import SVHO

    hand, obj = analytic_tsdf(64)
    t0 = time.perf_counter()
    with torch.enable_grad():
        ae = fit_ae([hand, obj], a.fit_steps)
    fit_s = time.perf_counter() - t0
    model = SVHO("cpu", ae, ae).eval()
    idx = {"hand": ae.encode_indices(hand[None])[0], "object": ae.encode_indices(obj[None])[0]}
    views = fake_views()
    wTh = np.eye(4)
    rows = []
    t_cls, pred = timed(lambda: predict_views(model, views, wTh), a.repeats)
    t_fuse, _ = timed(lambda: fuse_indices(model, pred, None, "mean"), a.repeats)
    for res in (64, 128):
        for mode in ("dense", "near"):
            def run():
                faces = 0
                for part in ("hand", "object"):
                    _, mesh, t = decode_part(model, part, idx[part], res, mode)
                    faces += len(mesh.faces)
                return faces
            t_dec, faces = timed(run, a.repeats if mode == "near" or res == 64 else 1)
            pts = {}
            ae.decode_grid(ae.codes_from_indices(idx["hand"][None])[0], res, mode=mode, stats=pts)
            total = t_cls + t_fuse + t_dec
            rows.append((f"{res}³", mode, t_cls, t_dec, total, pts["points"], faces))

    # training throughput (batch 8)
    from hoi_core.models.pvqvae import sample_queries
    with torch.enable_grad():
        from hoi_core.models.pvqvae import PVQVAE
        m = PVQVAE("cpu")
        opt = torch.optim.Adam(m.parameters(), 1e-3)
        x = m.normalise(torch.stack([hand, obj] * 4))

        def ae_step():
            pts, gt = sample_queries(x, m.cfg.n_query, 0.5)
            loss, _, _ = m.loss(x, pts, gt)
            opt.zero_grad()
            loss.backward()
            opt.step()
        ae_step()
        t_ae, _ = timed(ae_step, a.repeats)
        opt2 = torch.optim.Adam(model.trainable_parameters(), 1e-3)
        S = model.cfg.image_size
        B = 8
        img = torch.rand(B, 3, S, S)
        K = torch.tensor([[S * 1.2, 0, S / 2], [0, S * 1.2, S / 2], [0, 0, 1.0]]).expand(B, 3, 3)
        cTh = torch.eye(4).expand(B, 4, 4).clone()
        cTh[:, 2, 3] = 0.6
        zh = idx["hand"][None].expand(B, -1, -1, -1)
        mk = torch.zeros(B, S, S, dtype=torch.long)
        model.train()

        def svho_step():
            out = model(img, K, cTh)
            loss, _ = model.loss(out, zh, zh, mk)
            opt2.zero_grad()
            loss.backward()
            opt2.step()
        svho_step()
        t_sv, _ = timed(svho_step, a.repeats)
        model.eval()

    print(f"# bench/reconstruct.py — {torch.get_num_threads()} torch threads, medians of {a.repeats} "
          f"(dense 128³: 1 run); AE fitted {a.fit_steps} steps in {fit_s:.0f} s\n")
    print("| output | decode | classify 8 views (s) | decode+marching, hand+object (s) | total 8-view (s) | "
          "points decoded (hand) | faces | goal |")
    print("|---|---|---|---|---|---|---|---|")
    for res, mode, tc, td, tt, npts, faces in rows:
        goal = "≤ 1 s" if res == "64³" else "≤ 3 s"
        ok = "ok" if tt <= (1.0 if res == "64³" else 3.0) else "missed"
        print(f"| {res} | {mode}{' (naive)' if mode == 'dense' else ' (ours)'} | {tc:.3f} | {td:.3f} | "
              f"{tt:.3f} | {npts} | {faces} | {goal}: {ok if mode == 'near' else '-'} |")
    print(f"\nfusion (mean, both parts): {t_fuse * 1000:.1f} ms")
    print("\n| training step (batch 8, CPU preset) | s/step | samples/s |\n|---|---|---|")
    print(f"| P-VQ-VAE 64³, {m.cfg.n_query} queries/sample | {t_ae:.3f} | {8 / t_ae:.1f} |")
    print(f"| SVHO {S}² crops, ResNet-18 width {model.cfg.resnet_width} | {t_sv:.3f} | {8 / t_sv:.1f} |")


def image_only_table(frame, repeats):
    from hoi_core.infer.image_only import Estimator, estimate, load_image_views, predict_2d
    from hoi_core.infer.reconstruct import reconstruct_frame
    from hoi_core.models.weights import path as shipped

    est = Estimator.load()
    views = load_image_views(frame)
    stage = {}
    totals = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        p2d = predict_2d(est, views)
        r = estimate(est, views, p2d)
        totals.append(time.perf_counter() - t0)
        for k, v in {**p2d.timings, **r["timings"]}.items():
            stage.setdefault(k, []).append(v)
    svho = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reconstruct_frame(frame, shipped("svho"))
        svho.append(time.perf_counter() - t0)
    print(f"# image-only route, 8 views of {frame}, {torch.get_num_threads()} torch threads, medians of {repeats}\n")
    print("| stage | seconds |\n|---|---|")
    for k, v in stage.items():
        print(f"| {k.removesuffix('_s')} | {statistics.median(v):.3f} |")
    tot = statistics.median(totals)
    print(f"| **total (ours)** | **{tot:.3f}** (goal ≤ 2 s: {'ok' if tot <= 2 else 'missed'}) |")
    print(f"| SVHO shipped, 8 views, annotated wrist (baseline) | {statistics.median(svho):.3f} |\n")


if __name__ == "__main__":
    main()
