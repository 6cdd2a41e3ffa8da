"""Amodal (unoccluded) instance masks by rasterising each mesh alone, and BOP-style statistics.

numpy only, so it runs inside a stock Blender (the renderer's writer uses it); the BOP/COCO export and
the real-dataset import share its :func:`bbox`. A pixel belongs to an instance's amodal mask when
its centre (u + 0.5, v + 0.5) falls inside one of the mesh's projected triangles (edges count as
inside) — the convention of the BOP toolkit's renderer. Cycles' visible mask (Object Index pass) takes
the first sample of each pixel, which is jittered inside the pixel filter, so at silhouettes it can
differ from a centre sample by a pixel; the writer therefore stores ``amodal | visible`` and an amodal
mask always contains its instance's visible pixels.

This costs milliseconds per view, where rendering each instance alone in Cycles (an extra view
layer at 1 sample) doubled the render time of a 256² frame on 2 cores (measured 11.4 → 22 s per view).
Triangles with a vertex closer than ``near`` to the camera plane are left out (the rigs keep every
instance 0.2 m or more in front of the cameras).
"""
from __future__ import annotations

import numpy as np

_CHUNK = 1 << 21   # pixel tests per pass (bounded temporaries)


def _screen(vertices, K, cTw):
    """Camera-frame depth and pixel coordinates shifted so pixel centres are integers."""
    v = np.asarray(vertices, np.float64)
    T = np.asarray(cTw, np.float64)
    pc = v @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    K = np.asarray(K, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 2] - 0.5
        w = K[1, 1] * pc[:, 1] / z + K[1, 2] - 0.5
    return u, w, z


def fragments(tu, tw, width: int, height: int, dtype=np.float64):
    """Rasterise 2D triangles: ``tu``, ``tw`` (F, 3) are the corners' column and row coordinates with
    pixel centres at integers. Yields chunks ``(pixel, tri, bary)`` — flat pixel indices (row-major,
    ``width`` columns), the covering triangle's index and its barycentric weights (n, 3) — for every
    pixel centre inside a triangle (edges count as inside, so a centre on a shared edge appears once
    per triangle). Temporaries stay below ``_CHUNK`` pixel tests. ``dtype`` is the arithmetic's
    float type: float32 is about twice as fast and may misplace a pixel centre within ~1e-6 of the
    image size from an edge (texture baking's texel lookup uses it; z-buffers keep float64)."""
    W, H = int(width), int(height)
    tu, tw = np.asarray(tu, dtype), np.asarray(tw, dtype)
    if not len(tu):
        return
    ok = np.isfinite(tu).all(1) & np.isfinite(tw).all(1)
    x0 = np.maximum(np.ceil(np.where(ok, tu.min(1), 0)), 0).astype(np.int64)
    x1 = np.minimum(np.floor(np.where(ok, tu.max(1), -1)), W - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(np.where(ok, tw.min(1), 0)), 0).astype(np.int64)
    y1 = np.minimum(np.floor(np.where(ok, tw.max(1), -1)), H - 1).astype(np.int64)
    nx, ny = x1 - x0 + 1, y1 - y0 + 1
    ids = np.nonzero(ok & (nx > 0) & (ny > 0))[0]
    tu, tw, x0, y0, nx, ny = tu[ids], tw[ids], x0[ids], y0[ids], nx[ids], ny[ids]
    counts = nx * ny
    ends = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + _CHUNK, side="right"))
        stop = max(stop, start + 1)
        c = counts[start:stop]
        it = np.int32 if W * H < 2**31 else np.int64
        tri = np.repeat(np.arange(start, stop, dtype=it), c)
        local = np.arange(int(c.sum()), dtype=it) - np.repeat((np.cumsum(c) - c).astype(it), c)
        nxt = nx.astype(it)[tri]
        px = x0.astype(it)[tri] + local % nxt
        py = y0.astype(it)[tri] + local // nxt
        px_f, py_f = px.astype(dtype), py.astype(dtype)
        ax, ay = tu[tri, 0], tw[tri, 0]
        bx, by = tu[tri, 1], tw[tri, 1]
        cx, cy = tu[tri, 2], tw[tri, 2]
        e0 = (bx - ax) * (py_f - ay) - (by - ay) * (px_f - ax)   # weight of corner c
        e1 = (cx - bx) * (py_f - by) - (cy - by) * (px_f - bx)   # weight of corner a
        e2 = (ax - cx) * (py_f - cy) - (ay - cy) * (px_f - cx)   # weight of corner b
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
        inside &= area != 0
        area = np.where(inside, area, 1.0)
        bary = np.stack([e1, e2, e0], axis=1)[inside] / area[inside, None]
        yield py[inside] * W + px[inside], ids[tri[inside]], bary
        start = stop


def coverage(vertices, faces, K, cTw, width: int, height: int, near: float = 1e-4) -> np.ndarray:
    """(H, W) bool: pixel centres covered by the triangles ``faces`` of world-frame ``vertices``
    seen by the OpenCV camera ``K``, ``cTw``."""
    W, H = int(width), int(height)
    out = np.zeros(H * W, bool)
    f = np.asarray(faces, np.int64)
    if not len(f):
        return out.reshape(H, W)
    u, w, z = _screen(vertices, K, cTw)
    f = f[(z[f] > near).all(axis=1)]
    for pix, _, _ in fragments(u[f], w[f], W, H):
        out[pix] = True
    return out.reshape(H, W)


def zbuffer(vertices, faces, K, cTw, width: int, height: int, near: float = 1e-4):
    """The nearest surface per pixel centre: ``(depth, tri)``, (H, W) float64 camera-frame z in metres
    (``inf`` where nothing is seen; perspective-correct interpolation) and (H, W) int64 face index
    (-1 where nothing is seen). Triangles with a corner closer than ``near`` are left out."""
    W, H = int(width), int(height)
    depth = np.full(H * W, np.inf)
    tri_out = np.full(H * W, -1, np.int64)
    f = np.asarray(faces, np.int64)
    if len(f):
        u, w, z = _screen(vertices, K, cTw)
        keep = np.nonzero((z[f] > near).all(axis=1))[0]
        fk = f[keep]
        inv_z = 1.0 / np.where(z > near, z, 1.0)
        for pix, t, b in fragments(u[fk], w[fk], W, H):
            zf = 1.0 / np.einsum("ij,ij->i", b, inv_z[fk[t]])
            order = np.lexsort((zf, pix))
            pix, zf, t = pix[order], zf[order], t[order]
            first = np.ones(len(pix), bool)
            first[1:] = pix[1:] != pix[:-1]
            pix, zf, t = pix[first], zf[first], t[first]
            closer = zf < depth[pix]
            depth[pix[closer]] = zf[closer]
            tri_out[pix[closer]] = keep[t[closer]]
    return depth.reshape(H, W), tri_out.reshape(H, W)


def bbox(mask: np.ndarray) -> list[int]:
    """[x, y, width, height] of the True pixels (BOP's ``calc_2d_bbox``); [-1, -1, -1, -1] if none."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def instance_stats(iid: int, instance: np.ndarray, depth: np.ndarray, amodal: np.ndarray | None) -> dict:
    """BOP ``scene_gt_info`` fields of instance ``iid`` in one view (``amodal`` None: the table)."""
    vis = instance == iid
    st = {"id": int(iid), "px_count_visib": int(vis.sum()), "px_count_valid": int((vis & (depth > 0)).sum()),
          "bbox_visib": bbox(vis)}
    if amodal is not None:
        n_all = int(amodal.sum())
        st.update(px_count_all=n_all, bbox_obj=bbox(amodal),
                  visib_fract=float(st["px_count_visib"] / n_all) if n_all else 0.0)
    return st
