"""Bake colour textures from calibrated views (numpy only; docs/texture.md).

For every texel of a part's UV atlas (:func:`hoi_core.texture.atlas.unwrap`) the bake finds the
surface point and smooth normal it stands for, then, in every view:

* **visibility** — the point must face the camera (cos θ ≥ ``cos_min``), project inside the image,
  and be the nearest surface there: a z-buffer of *all* parts (hand and object together,
  :func:`hoi_core.data.raster.zbuffer`) must show this part at that pixel, no more than
  ``tol + 1.5 · (z / f) · tan θ`` in front of the point (the slack grows with the pixel's footprint on
  a slanted surface). The part's silhouette in the z-buffer is eroded by ``erode`` pixels so a texel
  at the outline does not take background colour from a slightly misplaced mesh; an optional
  segmentation mask per view and part narrows it further. A texel hidden by the hand in a view is
  therefore never coloured by that view.
* **sample** — bilinear, in linear RGB (the PNGs are sRGB), weight ``cos² θ / z²`` (views that see
  the surface head-on and from close by count most).

The views' samples are blended robustly: the sample whose luminance is the weighted median is the
reference, samples further than ``outlier`` (sRGB, any channel) from it are dropped (a view whose
segmentation or pose is wrong), the rest are averaged in linear RGB. Texels no view saw, and the
gutters between charts, are filled from their neighbours by push-pull (a mip pyramid of the seen
texels, averaged down and interpolated back up). A part no view saw at all takes a flat colour.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from hoi_core.data.raster import fragments, zbuffer
from hoi_core.errors import InputError
from hoi_core.geometry.mesh import vertex_normals
from hoi_core.result import Mesh
from hoi_core.scene.sample import linear_to_srgb, srgb_to_linear

#: the colour a part gets when no view saw any of it (sRGB, a neutral light grey)
FLAT_SRGB = (0.6, 0.6, 0.6)


@dataclass
class BakeView:
    """One calibrated view: OpenCV ``K``/``cTw``, the image as (H, W, 3) sRGB floats in [0, 1] or
    uint8, and optional per-part segmentation masks ((H, W) bool, True = this part)."""

    K: np.ndarray
    cTw: np.ndarray
    image: np.ndarray
    masks: dict = field(default_factory=dict)

    def __post_init__(self):
        self.K = np.asarray(self.K, np.float64)
        self.cTw = np.asarray(self.cTw, np.float64)
        im = np.asarray(self.image)
        if im.ndim != 3 or im.shape[2] < 3:
            raise InputError(f"a bake view's image must be (H, W, 3|4), got {im.shape}")
        im = im[..., :3]
        self.image = (im.astype(np.float32) / 255.0) if im.dtype == np.uint8 else np.clip(im, 0, 1).astype(np.float32)
        for k, m in self.masks.items():
            m = np.asarray(m, bool)
            if m.shape != self.image.shape[:2]:
                raise InputError(f"mask {k!r} is {m.shape}, the image {self.image.shape[:2]}")
            self.masks[k] = m


@dataclass
class BakeStats:
    """Per part: texels covered by the atlas, those some view coloured, and samples per view."""

    texels: int = 0
    seen: int = 0
    per_view: list = field(default_factory=list)
    rejected: int = 0   # samples the robust blend dropped

    @property
    def seen_fraction(self) -> float:
        return self.seen / self.texels if self.texels else 0.0


def texels(mesh: Mesh, size: int):
    """The atlas texels the mesh's triangles cover: flat texel index (row-major, row 0 = v = 1),
    face index and barycentric weights. A texel centre on a shared edge is kept once."""
    if mesh.uv is None:
        raise InputError("baking needs a mesh with uv coordinates (unwrap it first)")
    S = int(size)
    uv = mesh.uv.astype(np.float64)
    f = mesh.faces.astype(np.int64)
    tu = uv[f, 0] * S - 0.5
    tw = (1.0 - uv[f, 1]) * S - 0.5
    pix, tri, bary = [], [], []
    for p, t, b in fragments(tu, tw, S, S, dtype=np.float32):
        pix.append(p)
        tri.append(t)
        bary.append(b)
    if not pix:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    pix, tri, bary = np.concatenate(pix), np.concatenate(tri), np.concatenate(bary)
    pix, first = np.unique(pix, return_index=True)
    return pix, tri[first], bary[first]


def texel_surface(mesh: Mesh, size: int):
    """The atlas texels of ``mesh`` (:func:`texels`) with the surface point and smooth unit normal
    each stands for: ``(pix, P, N)``, P and N (T, 3) float32 in the mesh's frame. Normals are those
    of the welded mesh, so they are continuous across UV seams."""
    pix, tri, bary = texels(mesh, size)
    if not len(pix):
        return pix, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    welded = mesh.welded()
    vn = vertex_normals(welded.vertices, welded.faces)
    vn = vn[mesh.vmap] if mesh.vmap is not None else vn
    fv = mesh.faces[tri]
    bary = bary.astype(np.float32)
    P = np.einsum("ij,ijk->ik", bary, mesh.vertices.astype(np.float32)[fv])
    N = np.einsum("ij,ijk->ik", bary, vn.astype(np.float32)[fv])
    N /= np.linalg.norm(N, axis=1, keepdims=True) + 1e-12
    return pix, P, N


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample (H, W, C) at continuous pixel coordinates with pixel centres at integers (clamped)."""
    H, W = image.shape[:2]
    x = np.clip(x, 0, W - 1)
    y = np.clip(y, 0, H - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2 if W > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2 if H > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    ax = (x - x0).astype(np.float32)[:, None]
    ay = (y - y0).astype(np.float32)[:, None]
    top = image[y0, x0] * (1 - ax) + image[y0, x1] * ax
    bot = image[y1, x0] * (1 - ax) + image[y1, x1] * ax
    return top * (1 - ay) + bot * ay


def _erode(mask: np.ndarray, r: int) -> np.ndarray:
    """Erode by ``r`` pixels with a 3x3 square (a bilinear sample's 2x2 footprint stays inside)."""
    m = mask.copy()
    for _ in range(int(r)):
        e = m.copy()
        e[1:] &= m[:-1]
        e[:-1] &= m[1:]
        m = e.copy()
        e[:, 1:] &= m[:, :-1]
        e[:, :-1] &= m[:, 1:]
        m = e
    return m


def push_pull(color: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the texels where ``known`` is False from their neighbours: average the known ones down a
    pyramid (2x2 blocks, weighted by how many are known), then fill each level's holes from the
    coarser level, bilinearly upsampled. (H, W, C) float in, same out; known texels keep their value.
    At full resolution only the unknown texels are interpolated (:func:`fill_unknown`)."""
    H, W, C = color.shape
    if known.all():
        return color
    if not known.any():
        raise InputError("push-pull needs at least one known texel")
    pix = np.flatnonzero(known)
    out = color.reshape(-1, C).copy()
    rest, values = fill_unknown(pix, out[pix], H, W)
    out[rest] = values.astype(color.dtype)
    return out.reshape(H, W, C)


def fill_unknown(pix: np.ndarray, values: np.ndarray, H: int, W: int):
    """Push-pull from sparse known texels: ``pix`` flat indices (row-major, ``W`` columns) of the
    known texels of an (H, W) image and their ``values`` (n, C). Returns the flat indices of the
    other texels and their fill (m, C). The first pyramid level (2x2 block sums) is made by
    bincount straight from the known texels, so no full-resolution array is built."""
    H1, W1 = (H + 1) // 2, (W + 1) // 2
    blk = (pix // W // 2) * W1 + (pix % W) // 2
    C = values.shape[1]
    c1 = np.stack([np.bincount(blk, values[:, ch], H1 * W1) for ch in range(C)], 1)
    w1 = np.bincount(blk, minlength=H1 * W1).astype(np.float32)
    known = np.zeros(H * W, bool)
    known[pix] = True
    rest = np.flatnonzero(~known)
    fill = _pyramid_fill(c1.astype(np.float32).reshape(H1, W1, C), w1.reshape(H1, W1))
    return rest, _fill_at(fill, rest // W, rest % W)


def _pyramid_fill(c: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Push-pull from one level up: ``c`` (h, w, C) weighted colour sums and ``w`` (h, w) weights of a
    level; returns its colour everywhere (averages where known, the coarser levels' fill elsewhere)."""
    levels = [(c, w)]
    while max(levels[-1][1].shape) > 1:
        c, w = levels[-1]
        h, wd = c.shape[:2]
        ph, pw = h % 2, wd % 2
        if ph or pw:
            c = np.pad(c, ((0, ph), (0, pw), (0, 0)))
            w = np.pad(w, ((0, ph), (0, pw)))
        c2 = c.reshape(c.shape[0] // 2, 2, c.shape[1] // 2, 2, c.shape[2]).sum((1, 3))
        w2 = w.reshape(w.shape[0] // 2, 2, w.shape[1] // 2, 2).sum((1, 3))
        levels.append((c2, w2))
    c, w = levels[-1]
    fill = np.where(w[..., None] > 0, c / np.maximum(w[..., None], 1e-12), 0)
    for c, w in reversed(levels[:-1]):
        h, wd = w.shape
        up = _upsample(fill, h, wd)
        a = np.minimum(w, 1)[..., None]
        fill = (c / np.maximum(w[..., None], 1e-12)) * a + up * (1 - a)
    return fill


def _taps(i: np.ndarray, nc: int):
    """Bilinear taps of finer-level texel indices ``i`` into a level of ``nc`` texels, half the
    resolution (texel centres aligned): the two coarse indices and the weight of the second."""
    x = (i + 0.5) / 2 - 0.5
    x0 = np.clip(np.floor(x).astype(np.int64), 0, nc - 1)
    return x0, np.minimum(x0 + 1, nc - 1), np.clip(x - x0, 0, 1).astype(np.float32)


def _fill_at(fill: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """The half-resolution ``fill`` interpolated bilinearly at full-resolution texels (ys, xs)."""
    y0, y1, ay = _taps(ys, fill.shape[0])
    x0, x1, ax = _taps(xs, fill.shape[1])
    ay, ax = ay[:, None], ax[:, None]
    return ((fill[y0, x0] * (1 - ax) + fill[y0, x1] * ax) * (1 - ay)
            + (fill[y1, x0] * (1 - ax) + fill[y1, x1] * ax) * ay)


def _upsample(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bilinear upsampling of a level to the next finer (h, w) (texel centres aligned), one axis
    at a time."""
    y0, y1, ay = _taps(np.arange(h), img.shape[0])
    rows = img[y0] * (1 - ay)[:, None, None] + img[y1] * ay[:, None, None]
    x0, x1, ax = _taps(np.arange(w), img.shape[1])
    return rows[:, x0] * (1 - ax)[None, :, None] + rows[:, x1] * ax[None, :, None]


def visible(P: np.ndarray, N: np.ndarray, bv: BakeView, depth: np.ndarray, region: np.ndarray, *,
            cos_min: float = 0.2, tol: float = 0.002):
    """Which surface points (P, N: (T, 3) world frame, float32) the view sees: facing the camera
    (cos θ ≥ ``cos_min``), projecting inside the image onto a pixel of ``region`` (the part's own,
    eroded pixels of the z-buffer) and no further than ``tol + 1.5 · (z / f) · tan θ`` behind the
    z-buffer's ``depth`` there. Returns the points' indices and their pixel coordinates ``u``, ``v``
    (pixel centres at +0.5), depth ``z`` and ``cos θ``."""
    H, W = depth.shape
    R, t = bv.cTw[:3, :3].astype(np.float32), bv.cTw[:3, 3].astype(np.float32)
    ray = (-R.T @ t)[None, :] - P
    dist = np.sqrt(np.einsum("ij,ij->i", ray, ray))
    cos = np.einsum("ij,ij->i", N, ray) / np.maximum(dist, 1e-12)
    idx = np.nonzero(cos >= cos_min)[0]
    pc = P[idx] @ R.T + t
    z = pc[:, 2]
    ok = z > 1e-4
    zs = np.where(ok, z, 1.0)
    u = bv.K[0, 0] * pc[:, 0] / zs + bv.K[0, 2]
    v = bv.K[1, 1] * pc[:, 1] / zs + bv.K[1, 2]
    ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
    idx, u, v, z, c = idx[ok], u[ok], v[ok], z[ok], cos[idx][ok]
    col, row = u.astype(np.int64), v.astype(np.int64)
    tan = np.sqrt(np.maximum(1 - c * c, 0)) / c
    ok = region[row, col] & (z <= depth[row, col] + tol + 1.5 * (z / bv.K[0, 0]) * tan)
    return idx[ok], u[ok], v[ok], z[ok], c[ok]


def bake(parts: dict, views: list, size: int = 1024, *, cos_min: float = 0.2, tol: float = 0.002,
         erode: int = 1, outlier: float = 0.15, flat=FLAT_SRGB, workers: int | None = None):
    """Bake a texture per part.

    ``parts``: name -> world-frame :class:`Mesh` with ``uv`` (and ``vmap``, so normals are smooth
    across seams); every part occludes every other. ``views``: :class:`BakeView` list.
    ``workers``: threads, one part each (default: one per part, up to the CPUs this process may use).
    Returns ``({name: (size, size, 3) uint8 sRGB}, {name: BakeStats})``; texture row 0 is v = 1.
    """
    S = int(size)
    if not parts:
        raise InputError("nothing to bake: no meshes")
    names = list(parts)
    # one z-buffer per view over all parts, remembering which part owns each face
    allv, allf, owner, off = [], [], [], 0
    for k, n in enumerate(names):
        m = parts[n]
        allv.append(m.vertices.astype(np.float64))
        allf.append(m.faces.astype(np.int64) + off)
        owner.append(np.full(len(m.faces), k, np.int64))
        off += len(m.vertices)
    allv, allf, owner = np.concatenate(allv), np.concatenate(allf), np.concatenate(owner)
    buffers = []
    for bv in views:
        H, W = bv.image.shape[:2]
        depth, tri = zbuffer(allv, allf, bv.K, bv.cTw, W, H)
        own = np.where(tri >= 0, owner[np.maximum(tri, 0)], -1)
        buffers.append((depth, own))

    for bv in views:
        _both(bv)                     # the views' sRGB + linear images, once, before the threads share them

    def one(k, n):
        m = parts[n]
        pix, P, N = texel_surface(m, S)
        st = BakeStats(texels=len(pix))
        if not len(pix):
            return _flat(flat, S), st
        ids, srgb, lin, wts = [], [], [], []     # one entry per (texel, view that sees it)
        for bv, (depth, own) in zip(views, buffers):
            region = _erode(own == k, erode)
            if n in bv.masks:
                region &= _erode(bv.masks[n], erode)
            idx, u, v, z, c = visible(P, N, bv, depth, region, cos_min=cos_min, tol=tol)
            st.per_view.append(int(len(idx)))
            if not len(idx):
                continue
            both = _bilinear(_both(bv), u - 0.5, v - 0.5)
            ids.append(idx)
            srgb.append(both[:, :3])
            lin.append(both[:, 3:])
            wts.append(c * c / (z * z))
        if not ids:
            return _flat(flat, S), st
        color, seen, rejected = _blend(np.concatenate(ids), np.concatenate(srgb), np.concatenate(lin),
                                       np.concatenate(wts), len(pix), outlier)
        st.seen, st.rejected = int(seen.sum()), int(rejected)
        # seen texels keep their colour, the rest take the push-pull fill; written as sRGB bytes
        ps, cs = pix[seen], color[seen]
        tex = np.empty((S * S, 3), np.uint8)
        tex[ps] = linear_to_srgb_u8(cs)
        rest, fill = fill_unknown(ps, cs, S, S)
        if len(rest):
            tex[rest] = linear_to_srgb_u8(fill)
        return tex.reshape(S, S, 3), st

    # the parts bake in parallel threads (numpy releases the GIL in its array loops)
    workers = max(1, min(len(names), int(workers or len(os.sched_getaffinity(0)))))
    if workers == 1:
        done = [one(k, n) for k, n in enumerate(names)]
    else:
        with ThreadPoolExecutor(workers) as pool:
            done = list(pool.map(one, range(len(names)), names))
    textures = {n: d[0] for n, d in zip(names, done)}
    stats = {n: d[1] for n, d in zip(names, done)}
    return textures, stats


def _flat(flat, S: int) -> np.ndarray:
    return np.tile(np.rint(np.asarray(flat) * 255).astype(np.uint8), (S, S, 1))


_LUT_N = 1 << 14
_LUT = None


def linear_to_srgb_u8(x: np.ndarray) -> np.ndarray:
    """Linear RGB floats to sRGB uint8 through a 16384-entry table (exact to the code value: the
    table's step, 1/16384 linear, moves sRGB by at most 0.8 of a code value near black)."""
    global _LUT
    if _LUT is None:
        _LUT = np.rint(linear_to_srgb((np.arange(_LUT_N + 1) / _LUT_N)) * 255).astype(np.uint8)
    i = np.rint(np.clip(x, 0, 1) * _LUT_N).astype(np.int32)
    return _LUT[i]


def _both(bv: BakeView) -> np.ndarray:
    """The view's image as (H, W, 6): sRGB and linear RGB side by side (one bilinear lookup)."""
    both = getattr(bv, "_both", None)
    if both is None:
        both = np.concatenate([bv.image, srgb_to_linear(bv.image).astype(np.float32)], axis=2)
        bv._both = both
    return both


def _blend(ids, srgb, lin, wts, n: int, outlier: float):
    """Robust per-texel blend of samples: texel index ``ids`` (M,), colour in sRGB and linear RGB
    (M, 3), weight (M,) > 0, for ``n`` texels. The reference of a texel is its sample whose
    luminance is the weighted median; samples more than ``outlier`` from it (sRGB, any channel) are
    dropped and the rest averaged in linear RGB. Returns linear colours (n, 3), the seen mask (n,) and
    how many samples were dropped."""
    order = np.argsort(ids, kind="stable")        # by texel (the views' runs are sorted already)
    ids, srgb, lin, wts = ids[order], srgb[order], lin[order], wts[order]
    count = np.bincount(ids, minlength=n)
    seen = count > 0
    start = np.cumsum(count) - count
    # each seen texel's samples side by side (row = texel, at most one column per view), sorted by
    # luminance; the weighted median is the first whose cumulative weight reaches half the total
    rows = np.cumsum(seen)[ids] - 1
    cols = np.arange(len(ids)) - start[ids]
    V = int(count.max())
    L = np.full((int(seen.sum()), V), np.inf, np.float32)
    L[rows, cols] = srgb @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    Wd = np.zeros(L.shape, np.float32)
    Wd[rows, cols] = wts
    rank = np.argsort(L, axis=1)
    cum = np.cumsum(np.take_along_axis(Wd, rank, 1), 1)
    k = np.argmax(cum >= 0.5 * cum[:, -1:], axis=1)
    med = np.zeros(n, np.int64)
    med[seen] = start[seen] + rank[np.arange(len(k)), k]
    ref = srgb[med[ids]]
    d = np.abs(srgb - ref)
    keep = (d[:, 0] <= outlier) & (d[:, 1] <= outlier) & (d[:, 2] <= outlier)
    w = np.where(keep, wts, 0).astype(np.float64)
    wsum = np.bincount(ids, w, minlength=n)
    color = np.stack([np.bincount(ids, w * lin[:, c], minlength=n) for c in range(3)], 1)
    color = (color / np.maximum(wsum, 1e-300)[:, None]).astype(np.float32)
    return color, seen, int((~keep).sum())


def load_image(path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 sRGB (Pillow; alpha dropped); errors name the file."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read view image {path}: {e}") from None


def texture_result(result, size: int = 1024, masks: dict | None = None, padding: int = 2, **kw):
    """``result`` with its hand and object unwrapped (:func:`~hoi_core.texture.atlas.unwrap`) and
    textured from its views' images (views without an image are skipped).

    ``masks``: optional ``{view name: {"hand"|"object": (H, W) bool}}`` segmentation per view.
    Returns ``(Result, {part: BakeStats}, timings)``; the input is not modified.
    """
    import copy
    import time

    from hoi_core.texture.atlas import unwrap, unwrap_hand

    t0 = time.perf_counter()
    out = copy.copy(result)
    names = [p for p in ("hand", "object") if getattr(result, p) is not None]
    if not names:
        raise InputError("the result has neither a hand nor an object mesh to texture")
    views = []
    for v in result.views:
        if v.image is None:
            continue
        img = load_image(v.image)
        if img.shape[:2] != (v.height, v.width):
            raise InputError(f"view {v.name}: image {v.image} is {img.shape[1]}x{img.shape[0]}, "
                             f"the camera says {v.width}x{v.height}")
        views.append(BakeView(v.K, v.cTw, img, dict((masks or {}).get(v.name, {}))))
    if not views:
        raise InputError("the result has no view images to bake textures from")
    t1 = time.perf_counter()
    parts_h = {p: (unwrap_hand if p == "hand" else unwrap)(getattr(result, p), size, padding) for p in names}
    t2 = time.perf_counter()
    parts_w = {p: m.transformed(result.wTh) for p, m in parts_h.items()}
    tex, stats = bake(parts_w, views, size, **kw)
    t3 = time.perf_counter()
    for p in names:
        setattr(out, p, parts_h[p])
        setattr(out, f"{p}_texture", tex[p])
    out.timings = {**result.timings, "texture_load_s": round(t1 - t0, 4), "texture_unwrap_s": round(t2 - t1, 4),
                   "texture_bake_s": round(t3 - t2, 4)}
    out.source = {**result.source, "texture": f"baked from {len(views)} views at {int(size)}px",
                  **{f"texture_{p}_seen": round(stats[p].seen_fraction, 4) for p in names}}
    return out, stats, {"load_s": t1 - t0, "unwrap_s": t2 - t1, "bake_s": t3 - t2}
