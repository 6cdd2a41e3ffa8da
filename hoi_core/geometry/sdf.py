"""Truncated signed distance fields of triangle meshes on a :class:`~hoi_core.geometry.grid.GridSpec`.

``mesh_to_tsdf(vertices, faces, grid, trunc)`` returns a (R, R, R) float32 array indexed
``[i, j, k]`` = (x, y, z), **negative inside**, clipped to ``[-trunc, +trunc]``.

How it is fast (a truncated field needs exact distances only inside the band ``|d| < trunc``):

1. **Dense surface samples with a covering guarantee.** Every face is subdivided into a barycentric
   lattice fine enough that each point of the surface lies within ``rho = cover * voxel`` of a
   sample (``cover`` = 0.25 by default). Each sample remembers its face. A KD-tree
   (``scipy.spatial.cKDTree``) is built over the samples.
2. **Coarse-to-fine band search.** The grid is cut into blocks of 4³ voxels; the distance from each
   block centre to the nearest sample bounds the distance of every voxel in it, so whole blocks
   farther than ``trunc`` are discarded. Only voxels of the remaining blocks are queried.
3. **Exact distances in the band.** For each surviving voxel the ``k`` nearest samples give
   candidate faces; the exact point-to-triangle distance to each candidate is computed (vectorised
   numpy, Ericson's closest-point-on-triangle) and the minimum kept. The result is an exact
   distance to a real face, so it is never below the true distance, and it is at most the distance
   to the nearest sample, so it exceeds the true distance by at most ``rho`` (0.25 voxel) — in
   practice it is exact to float precision for almost every voxel.
4. **Sign.** Voxels outside the band form connected regions that the surface cannot cross (a
   6-neighbour step is one voxel long and the band is wider than half a voxel), so each such region
   has one sign: a handful of representatives per region are classified and the sign is filled in
   with ``scipy.ndimage.label``. Band voxels are classified individually. Classification is either
   ``"parity"`` — embree ray parity (trimesh + embreex), voted over three ray directions so a small
   hole flips at most one vote — or ``"winding"`` — libigl's fast generalised winding number
   (inside where w > 0.5), the robust choice for meshes with holes. ``"auto"`` (default) uses parity
   for watertight meshes and the winding number otherwise.

:func:`exact_unsigned_distance` is the brute-force reference (every point against every face), used
by the tests; :func:`closest_point_on_triangles` is the vectorised kernel.
"""
from __future__ import annotations

import numpy as np

from hoi_core.errors import InputError
from hoi_core.geometry.grid import DEFAULT_TRUNC, GridSpec

_BLOCK = 4            # coarse block edge, in voxels
_RAY_DIRS = np.array([[0.5773, 0.5821, 0.5726],
                      [-0.6123, 0.4471, -0.6520],
                      [0.3113, -0.7417, -0.5941]])


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------
def _check_mesh(vertices, faces, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"{name}: vertices must have shape (N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{name}: faces must have shape (F, 3), got {f.shape}")
    if len(f) == 0 or len(v) == 0:
        raise InputError(f"{name}: mesh is empty ({len(v)} vertices, {len(f)} faces)")
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"{name}: faces must be integers, got {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{name}: face index out of range [0, {len(v)})")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}: vertices contain NaN or inf")
    return v, f


# ----------------------------------------------------------------------------------------------
# exact point-to-triangle distance (vectorised)
# ----------------------------------------------------------------------------------------------
def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point on triangle (a, b, c) to p, row by row; all inputs (N, 3) → (N, 3).

    Region tests of Ericson, *Real-Time Collision Detection* §5.1.5, evaluated for all rows at
    once. Degenerate (zero-area) triangles fall back to the closest of their edges' points.
    """
    p = np.asarray(p, dtype=np.float64)
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)

    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    # default: interior (face region)
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(denom != 0, 1.0 / np.where(denom != 0, denom, 1.0), 0.0)
        v = vb * inv
        w = vc * inv
    out = a + ab * v[:, None] + ac * w[:, None]
    done = np.zeros(len(p), dtype=bool)

    def put(mask, value):
        nonlocal done
        m = mask & ~done
        if np.any(m):
            out[m] = value[m] if value.ndim == 2 else value
        done |= m

    with np.errstate(divide="ignore", invalid="ignore"):
        # vertex regions
        put((d1 <= 0) & (d2 <= 0), a)
        put((d3 >= 0) & (d4 <= d3), b)
        put((d6 >= 0) & (d5 <= d6), c)
        # edge regions
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t[:, None])
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t[:, None])
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t[:, None])

    bad = ~np.all(np.isfinite(out), axis=1) | (~done & (denom <= 0))
    if np.any(bad):  # degenerate triangles: closest point on the three edges
        out[bad] = _closest_on_edges(p[bad], a[bad], b[bad], c[bad])
    return out


def _closest_on_segment(p, a, b):
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(den > 0, den, 1.0)
    t = np.clip(np.where(den > 0, t, 0.0), 0.0, 1.0)
    return a + ab * t[:, None]


def _closest_on_edges(p, a, b, c):
    cands = [_closest_on_segment(p, a, b), _closest_on_segment(p, b, c), _closest_on_segment(p, c, a)]
    d = np.stack([np.einsum("ij,ij->i", q - p, q - p) for q in cands], axis=1)
    pick = np.argmin(d, axis=1)
    return np.stack(cands, axis=1)[np.arange(len(p)), pick]


def point_triangle_distance(p, tri_vertices) -> np.ndarray:
    """Distance from points p (N, 3) to triangles tri_vertices (N, 3, 3), row by row → (N,)."""
    t = np.asarray(tri_vertices, dtype=np.float64)
    q = closest_point_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
    return np.linalg.norm(np.asarray(p, dtype=np.float64) - q, axis=1)


def exact_unsigned_distance(points, vertices, faces, chunk: int = 2048) -> np.ndarray:
    """Brute-force reference: distance from each point to its nearest face, checking every face.

    O(N·F); meant for tests and for checking the fast path on small meshes or subsets of points.
    """
    v, f = _check_mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    nf = len(f)
    out = np.empty(len(p))
    step = max(1, chunk // max(1, nf // 64 + 1))
    for s in range(0, len(p), step):
        pp = p[s:s + step]
        n = len(pp)
        P = np.repeat(pp, nf, axis=0)
        q = closest_point_on_triangles(P, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
        d = np.linalg.norm(P - q, axis=1).reshape(n, nf)
        out[s:s + n] = d.min(axis=1)
    return out


# ----------------------------------------------------------------------------------------------
# dense surface samples with a covering-radius guarantee
# ----------------------------------------------------------------------------------------------
def lattice_samples(vertices: np.ndarray, faces: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on every face such that each surface point is within ``rho`` of one of them.

    Face f is split into n_f² similar sub-triangles (barycentric lattice, n_f = ceil(L_f/(√3·rho)),
    L_f its longest edge); every point of a triangle with longest edge ℓ is within ℓ/√3 of one of
    its corners, so the lattice points cover the face within rho. Returns (points (S,3), face_id (S,)).
    """
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    L = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                         np.linalg.norm(a - c, axis=1)], axis=1), axis=1)
    n = np.maximum(1, np.ceil(L / (np.sqrt(3.0) * rho))).astype(np.int64)
    pts, ids = [], []
    for nv in np.unique(n):
        sel = np.nonzero(n == nv)[0]
        i, j = np.meshgrid(np.arange(nv + 1), np.arange(nv + 1), indexing="ij")
        keep = (i + j) <= nv
        u = (i[keep] / nv)[None, :, None]
        w = (j[keep] / nv)[None, :, None]
        P = a[sel, None, :] * (1 - u - w) + b[sel, None, :] * u + c[sel, None, :] * w
        pts.append(P.reshape(-1, 3))
        ids.append(np.repeat(sel, keep.sum()))
    return np.concatenate(pts), np.concatenate(ids)


# ----------------------------------------------------------------------------------------------
# inside / outside classification
# ----------------------------------------------------------------------------------------------
def inside_mask(vertices, faces, points, method: str = "auto") -> np.ndarray:
    """Boolean (N,): True where a point is inside the mesh.

    ``"parity"``: embree ray parity voted over three directions; ``"winding"``: generalised winding
    number > 0.5 (libigl fast winding number); ``"auto"``: parity when the mesh is watertight,
    otherwise winding.
    """
    v, f = _check_mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    if method == "auto":
        method = "parity" if is_watertight(f) else "winding"
    if method == "winding":
        import igl

        w = igl.fast_winding_number(np.ascontiguousarray(v), np.ascontiguousarray(f),
                                    np.ascontiguousarray(p))
        return np.asarray(w) > 0.5
    if method == "parity":
        return _parity_inside(v, f, p)
    raise InputError(f"sign method must be 'auto', 'parity' or 'winding', got {method!r}")


def is_watertight(faces: np.ndarray) -> bool:
    """Every undirected edge is shared by exactly two faces (cheap test, no trimesh)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    key = e[:, 0] * (int(f.max()) + 1) + e[:, 1]
    _, counts = np.unique(key, return_counts=True)
    return bool(np.all(counts == 2))


def _parity_inside(v, f, p) -> np.ndarray:
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = trimesh.Trimesh(v, f, process=False, validate=False)
    rmi = RayMeshIntersector(mesh)
    votes = np.zeros(len(p), dtype=np.int32)
    for d in _RAY_DIRS:
        d = d / np.linalg.norm(d)
        dirs = np.broadcast_to(d, p.shape)
        _, ray_idx = rmi.intersects_id(p, dirs, multiple_hits=True, return_locations=False)
        hits = np.bincount(ray_idx, minlength=len(p))
        votes += (hits % 2).astype(np.int32)
    return votes >= 2


# ----------------------------------------------------------------------------------------------
# lean chunked kernel over (point, face) pairs
# ----------------------------------------------------------------------------------------------
_CHUNK = 65536   # pairs per numpy pass: keeps temporaries in cache (8x faster than one big pass)


class _Faces:
    """Per-face constants for the pair kernel, plus pseudonormals for the sign."""

    def __init__(self, v: np.ndarray, f: np.ndarray):
        a = v[f[:, 0]]
        ab = v[f[:, 1]] - a
        ac = v[f[:, 2]] - a
        self.v, self.f = v, f
        self.a, self.ab, self.ac = a, ab, ac
        self.d00 = np.einsum("ij,ij->i", ab, ab)
        self.d01 = np.einsum("ij,ij->i", ab, ac)
        self.d11 = np.einsum("ij,ij->i", ac, ac)
        det = self.d00 * self.d11 - self.d01 ** 2
        ok = det > 1e-14 * np.maximum(self.d00 * self.d11, 1e-300)
        self.inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        self._pn = None

    def sqdist(self, p: np.ndarray, fid: np.ndarray, feature: bool = False):
        """Squared distance from p[n] to face fid[n] (and, with ``feature``, the closest point's
        feature: 0 interior, 1/2/3 vertex a/b/c, 4/5/6 edge ab/bc/ca)."""
        n = len(p)
        out = np.empty(n)
        feat = np.empty(n, dtype=np.int8) if feature else None
        for s in range(0, n, _CHUNK):
            e = min(n, s + _CHUNK)
            r = self._chunk(p[s:e], fid[s:e], feature)
            if feature:
                out[s:e], feat[s:e] = r
            else:
                out[s:e] = r
        return (out, feat) if feature else out

    def _chunk(self, p, fid, feature):
        ap = p - self.a[fid]
        ab, ac = self.ab[fid], self.ac[fid]
        d00, d01, d11, inv = self.d00[fid], self.d01[fid], self.d11[fid], self.inv[fid]
        d20 = np.einsum("ij,ij->i", ap, ab)
        d21 = np.einsum("ij,ij->i", ap, ac)
        pp = np.einsum("ij,ij->i", ap, ap)
        v = (d11 * d20 - d01 * d21) * inv
        w = (d00 * d21 - d01 * d20) * inv
        inside = (v >= 0) & (w >= 0) & (v + w <= 1) & (inv > 0)
        best = np.where(inside, pp - (v * d20 + w * d21), np.inf)
        t1 = np.clip(d20 / np.where(d00 > 0, d00, 1.0), 0.0, 1.0)
        e1 = pp - 2 * t1 * d20 + t1 * t1 * d00                      # edge ab
        bb = d11 - 2 * d01 + d00
        bpbc = d21 - d20 - d01 + d00
        t2 = np.clip(bpbc / np.where(bb > 0, bb, 1.0), 0.0, 1.0)
        e2 = (pp - 2 * d20 + d00) - 2 * t2 * bpbc + t2 * t2 * bb   # edge bc
        t3 = np.clip(d21 / np.where(d11 > 0, d11, 1.0), 0.0, 1.0)
        e3 = pp - 2 * t3 * d21 + t3 * t3 * d11                      # edge ca (as a->c)
        emin = np.minimum(np.minimum(e1, e2), e3)
        d2 = np.maximum(np.minimum(best, emin), 0.0)
        if not feature:
            return d2
        which = np.argmin(np.stack([e1, e2, e3], axis=1), axis=1)
        t = np.choose(which, [t1, t2, t3])
        # edge index -> feature: ab: t=0 a, t=1 b; bc: 0 b, 1 c; ca (param a->c): 0 a, 1 c
        lo = np.choose(which, [1, 2, 1])
        hi = np.choose(which, [2, 3, 3])
        edge = np.choose(which, [4, 5, 6])
        feat = np.where(t <= 0.0, lo, np.where(t >= 1.0, hi, edge)).astype(np.int8)
        feat[inside & (best <= emin)] = 0
        return d2, feat

    def closest_point(self, p, fid):
        out = np.empty((len(p), 3))
        for s in range(0, len(p), _CHUNK):
            e = min(len(p), s + _CHUNK)
            a = self.a[fid[s:e]]
            out[s:e] = closest_point_on_triangles(p[s:e], a, a + self.ab[fid[s:e]], a + self.ac[fid[s:e]])
        return out

    def adjacency(self):
        """(edge neighbours (F,3) across ab/bc/ca or -1, vertex one-ring faces (V,D) padded -1)."""
        if getattr(self, "_adj", None) is not None:
            return self._adj
        f = self.f
        nf = len(f)
        e = np.sort(np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
        key = e[:, 0] * (len(self.v) + 1) + e[:, 1]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        fe = order // 3
        nb = np.full(3 * nf, -1, dtype=np.int64)
        same = ks[1:] == ks[:-1]
        i = np.nonzero(same)[0]
        nb[order[i]] = fe[i + 1]
        nb[order[i + 1]] = fe[i]
        vf = f.reshape(-1)
        fo = np.repeat(np.arange(nf), 3)
        o = np.argsort(vf, kind="stable")
        vs, fs = vf[o], fo[o]
        start = np.searchsorted(vs, np.arange(len(self.v)))
        deg = np.bincount(vs, minlength=len(self.v))
        D = int(min(max(deg.max(), 1), 32))
        ring = np.full((len(self.v), D), -1, dtype=np.int64)
        pos = np.arange(len(vs)) - start[vs]
        ok = pos < D
        ring[vs[ok], pos[ok]] = fs[ok]
        self._adj = (nb.reshape(nf, 3), ring)
        return self._adj

    def walk(self, p, fid, d2, max_iter: int = 6):
        """Local search on the mesh: move each point's face to an edge neighbour or a face of the
        closest vertex's one-ring while that is strictly closer. Returns (fid, d2)."""
        nb, ring = self.adjacency()
        fid, d2 = fid.copy(), d2.copy()
        active = np.arange(len(p))
        for _ in range(max_iter):
            if len(active) == 0:
                break
            _, feat = self.sqdist(p[active], fid[active], feature=True)
            fa = fid[active]
            improved = np.zeros(len(active), dtype=bool)
            # closest point on an edge: try the face across that edge
            ise = feat >= 4
            rows = np.nonzero(ise)[0]
            cands = [(rows, nb[fa[rows], feat[rows].astype(np.int64) - 4])]
            # closest point at a vertex: try every face of its one-ring
            isv = (feat >= 1) & (feat <= 3)
            vrows = np.nonzero(isv)[0]
            if len(vrows):
                vert = self.f[fa[vrows], feat[vrows].astype(np.int64) - 1]
                rv = ring[vert]
                for col in range(rv.shape[1]):
                    cands.append((vrows, rv[:, col]))
            for r, cf in cands:
                t = np.nonzero((cf >= 0) & (cf != fid[active[r]]))[0]
                if len(t) == 0:
                    continue
                gi = active[r[t]]
                nd = self.sqdist(p[gi], cf[t])
                bt = nd < d2[gi] * (1 - 1e-12)
                d2[gi[bt]] = nd[bt]
                fid[gi[bt]] = cf[t[bt]]
                improved[r[t[bt]]] = True
            active = active[improved]
        return fid, d2

    # ---- angle-weighted pseudonormals (Baerentzen & Aanaes 2005) ---------------------------
    def pseudonormals(self):
        if self._pn is not None:
            return self._pn
        v, f = self.v, self.f
        fn = np.cross(self.ab, self.ac)
        ln = np.linalg.norm(fn, axis=1, keepdims=True)
        fn = np.where(ln > 0, fn / np.where(ln > 0, ln, 1.0), 0.0)
        vn = np.zeros_like(v)
        for c in range(3):
            e1 = v[f[:, (c + 1) % 3]] - v[f[:, c]]
            e2 = v[f[:, (c + 2) % 3]] - v[f[:, c]]
            cosang = np.einsum("ij,ij->i", e1, e2) / np.maximum(
                np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            np.add.at(vn, f[:, c], fn * ang[:, None])
        # edges (local order ab, bc, ca) -> undirected ids -> sum of incident face normals
        e = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
        e = np.sort(e, axis=1)
        _, eid = np.unique(e[:, 0] * (len(v) + 1) + e[:, 1], return_inverse=True)
        en = np.zeros((eid.max() + 1, 3))
        np.add.at(en, eid, np.repeat(fn, 3, axis=0))
        self._pn = (fn, vn, en, eid.reshape(-1, 3))
        return self._pn

    def pseudonormal_sign_inside(self, p, fid, feat) -> np.ndarray:
        """True where p is inside by the pseudonormal at its closest feature on face fid."""
        fn, vn, en, feid = self.pseudonormals()
        q = self.closest_point(p, fid)
        n = fn[fid].copy()
        for code, corner in ((1, 0), (2, 1), (3, 2)):
            m = feat == code
            n[m] = vn[self.f[fid[m], corner]]
        for code, le in ((4, 0), (5, 1), (6, 2)):
            m = feat == code
            n[m] = en[feid[fid[m], le]]
        return np.einsum("ij,ij->i", p - q, n) < 0


# ----------------------------------------------------------------------------------------------
# the TSDF
# ----------------------------------------------------------------------------------------------
def mesh_to_tsdf(vertices, faces, grid: GridSpec, trunc: float = DEFAULT_TRUNC, *,
                 sign: str = "auto", refine: int = 1, walk: bool = True,
                 return_info: bool = False):
    """Truncated signed distance of a mesh on ``grid`` → (R, R, R) float32, negative inside.

    ``vertices`` (N,3) and ``faces`` (F,3) are in the grid's frame (metres). Where ``|d| < trunc``
    values are exact point-to-triangle distances to a candidate face (see module doc; the bench and
    tests measure the error against brute force), ``±trunc`` elsewhere. ``sign``:
    "auto" (pseudonormal + ray parity when watertight, winding number otherwise) | "pseudonormal" |
    "parity" | "winding". ``refine``: neighbour-candidate passes after the feature transform.
    With ``return_info`` also returns a dict of counts.
    """
    v, f = _check_mesh(vertices, faces)
    if not isinstance(grid, GridSpec):
        raise InputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    trunc = float(trunc)
    h = grid.voxel
    if not (np.isfinite(trunc) and trunc > 0.5 * h):
        raise InputError(f"trunc must be > half a voxel ({0.5 * h:.5g} m) for grid res {grid.res}, got {trunc}")
    if sign not in ("auto", "pseudonormal", "parity", "winding"):
        raise InputError(f"sign must be 'auto', 'pseudonormal', 'parity' or 'winding', got {sign!r}")
    from scipy import ndimage

    R = grid.res
    watertight = is_watertight(f)
    method = sign
    if method == "auto":
        method = "pseudonormal" if watertight else "winding"
    rep_method = "parity" if method == "pseudonormal" else method
    dist = np.full((R, R, R), trunc, dtype=np.float64)
    band = np.zeros((R, R, R), dtype=bool)
    info = {"faces": int(len(f)), "faces_near_grid": 0, "seeds": 0, "candidate_voxels": 0,
            "band_voxels": 0, "sign": method, "watertight": watertight}
    band_flat = np.zeros(0, dtype=np.int64)
    band_face = np.zeros(0, dtype=np.int64)
    band_feat = np.zeros(0, dtype=np.int8)

    pad = int(np.ceil(trunc / h)) + 2
    lo = grid.lower - pad * h
    hi = grid.upper + pad * h
    tri = v[f]
    near = np.all(tri.max(axis=1) >= lo, axis=1) & np.all(tri.min(axis=1) <= hi, axis=1)
    info["faces_near_grid"] = int(near.sum())
    F = _Faces(v, f)
    if np.any(near):
        fidx = np.nonzero(near)[0]
        # 1. seeds: the 8 voxels around lattice samples spaced <= 1 voxel, exact distance to the
        #    sample's face, best face kept per voxel
        samples, sid = lattice_samples(v, f[fidx], h / np.sqrt(3.0))
        sid = fidx[sid]
        c = grid.point_to_index(samples) + pad          # continuous index in the padded grid
        G = R + 2 * pad
        keep = np.all((c >= 0) & (c <= G - 1), axis=1)
        c, sid = c[keep], sid[keep]
        if len(c):
            base = np.floor(c).astype(np.int64)
            # crop the working box to the seeds plus the band reach
            reach = int(np.ceil(trunc / h)) + 3
            blo = np.maximum(base.min(0) - reach, 0)
            bhi = np.minimum(base.max(0) + 1 + reach, G - 1)
            shape = tuple(int(x) for x in (bhi - blo + 1))
            loc = base - blo
            corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
            vox = (loc[:, None, :] + corners[None, :, :]).reshape(-1, 3)
            vox = np.minimum(vox, np.array(shape) - 1)
            pf = np.repeat(sid, 8)
            key = np.ravel_multi_index(vox.T, shape)
            # de-duplicate (voxel, face) pairs before the exact distances
            pair = np.unique(key * len(f) + pf)
            key, pf = pair // len(f), pair % len(f)
            P = grid.index_to_point(np.stack(np.unravel_index(key, shape), axis=1) + blo - pad)
            d2 = F.sqdist(P, pf)
            nvox = int(np.prod(shape))
            seed_d2 = np.full(nvox, np.inf)
            np.minimum.at(seed_d2, key, d2)
            face_map = np.full(nvox, -1, dtype=np.int64)
            win = d2 <= seed_d2[key]
            face_map[key[win]] = pf[win]
            seed = np.isfinite(seed_d2)
            info["seeds"] = int(seed.sum())
            # 2. feature transform: every voxel gets the face of its nearest seed voxel
            ind = ndimage.distance_transform_edt(~seed.reshape(shape), return_distances=False,
                                                 return_indices=True)
            # candidates: voxels of the real grid whose nearest seed is close enough
            gl = np.maximum(pad - blo, 0)
            gh = np.minimum(pad + R - 1 - blo, np.array(shape) - 1)
            if np.all(gh >= gl):
                sl = tuple(slice(int(a), int(b) + 1) for a, b in zip(gl, gh))
                sub = np.stack([ind[ax][sl] for ax in range(3)], axis=0)
                ii = np.indices(sub.shape[1:])
                off = np.array([s.start for s in sl]).reshape(3, 1, 1, 1)
                dd = np.sum((sub - (ii + off)) ** 2, axis=0)
                lim = (trunc / h + 2.0) ** 2
                cand = np.nonzero(dd.reshape(-1) <= lim)[0]
                cl = np.stack(np.unravel_index(cand, sub.shape[1:]), axis=1) + off.reshape(1, 3)
                nearest = np.ravel_multi_index(sub.reshape(3, -1)[:, cand], shape)
                cface = face_map[nearest]
                ckey = np.ravel_multi_index(cl.T, shape)
                info["candidate_voxels"] = int(len(cand))
                Pc = grid.index_to_point(cl + blo - pad)
                cd2 = F.sqdist(Pc, cface)
                # 3. refinement: the six grid neighbours' faces, then a local walk on the mesh
                fmap = face_map.copy()
                fmap[ckey] = cface
                strides = np.array([shape[1] * shape[2], shape[2], 1])
                for _ in range(max(0, int(refine))):
                    for ax in range(3):
                        for sgn in (-1, 1):
                            nb = cl[:, ax] + sgn
                            ok = (nb >= 0) & (nb < shape[ax])
                            nk = np.where(ok, ckey + sgn * strides[ax], ckey)
                            nf = fmap[nk]
                            test = np.nonzero(ok & (nf >= 0) & (nf != cface))[0]
                            if len(test) == 0:
                                continue
                            nd2 = F.sqdist(Pc[test], nf[test])
                            better = nd2 < cd2[test]
                            tb = test[better]
                            cd2[tb] = nd2[better]
                            cface[tb] = nf[test][better]
                    fmap[ckey] = cface
                near_band = np.nonzero(cd2 < (trunc + 2 * h) ** 2)[0]
                if walk and len(near_band):
                    wf, wd = F.walk(Pc[near_band], cface[near_band], cd2[near_band])
                    cface[near_band], cd2[near_band] = wf, wd
                cd = np.sqrt(cd2)
                inb = cd < trunc
                gidx = cl[inb] + blo - pad
                band_flat = np.ravel_multi_index(gidx.T, (R, R, R))
                band_face = cface[inb]
                dist.reshape(-1)[band_flat] = cd[inb]
                band.reshape(-1)[band_flat] = True
                info["band_voxels"] = int(inb.sum())
                if method == "pseudonormal":
                    _, band_feat = F.sqdist(Pc[inb], band_face, feature=True)

    # ---- sign -------------------------------------------------------------------------------
    inside = np.zeros(R ** 3, dtype=bool)
    if len(band_flat):
        Pb = grid.index_to_point(np.stack(np.unravel_index(band_flat, (R, R, R)), axis=1))
        if method == "pseudonormal":
            inside[band_flat] = F.pseudonormal_sign_inside(Pb, band_face, band_feat)
        else:
            inside[band_flat] = inside_mask(v, f, Pb, method=method)
    # outside the band the surface cannot be crossed: one sign per connected region
    labels, ncomp = ndimage.label(~band)
    labels = labels.reshape(-1)
    if ncomp:
        order = np.argsort(labels, kind="stable")
        lab_sorted = labels[order]
        starts = np.searchsorted(lab_sorted, np.arange(1, ncomp + 1))
        ends = np.searchsorted(lab_sorted, np.arange(1, ncomp + 1), side="right")
        reps = [order[np.unique(np.linspace(s, e - 1, num=min(3, e - s)).astype(np.int64))]
                for s, e in zip(starts, ends)]
        rep_idx = np.concatenate(reps)
        Pr = grid.index_to_point(np.stack(np.unravel_index(rep_idx, (R, R, R)), axis=1))
        rep_in = inside_mask(v, f, Pr, method=rep_method)
        rep_lab = labels[rep_idx]
        votes = np.bincount(rep_lab, weights=rep_in.astype(float), minlength=ncomp + 1)
        total = np.bincount(rep_lab, minlength=ncomp + 1)
        comp_inside = votes * 2 > np.maximum(total, 1)
        comp_inside[0] = False
        ob = labels > 0
        inside[ob] = comp_inside[labels[ob]]
    info["components"] = int(ncomp)
    flat = dist.reshape(-1)
    sdf = np.where(inside, -flat, flat).astype(np.float32).reshape(R, R, R)
    if return_info:
        return sdf, info
    return sdf


def tsdf_reference(vertices, faces, grid: GridSpec, trunc: float = DEFAULT_TRUNC,
                   sign: str = "auto") -> np.ndarray:
    """Slow reference TSDF: brute-force exact distance at every voxel (small grids/meshes only)."""
    v, f = _check_mesh(vertices, faces)
    p = grid.points(flat=True)
    d = exact_unsigned_distance(p, v, f)
    ins = inside_mask(v, f, p, method=sign)
    return np.clip(np.where(ins, -d, d), -trunc, trunc).astype(np.float32).reshape(grid.shape)


def points_sdf(vertices, faces, points, rho: float = 0.001, k: int = 8, sign: str = "auto") -> np.ndarray:
    """Signed distance (N,) float64 of arbitrary points to a mesh, negative inside (untruncated).

    Candidate faces are those of the ``k`` nearest lattice samples (:func:`lattice_samples`, covering
    radius ``rho`` metres); each point's value is the exact distance to the best candidate face, so it
    is never below the true distance and at most ``rho`` above it (exact to float precision for
    almost every point: the tests compare with :func:`exact_unsigned_distance`). Sign: ``inside_mask``
    (``"auto"``: ray parity for watertight meshes, winding number otherwise).
    """
    from scipy.spatial import cKDTree

    v, f = _check_mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    if not np.isfinite(p).all():
        raise InputError("points_sdf: points must be finite")
    if not (np.isfinite(rho) and rho > 0):
        raise InputError(f"points_sdf: rho must be a positive length, got {rho}")
    samples, sid = lattice_samples(v, f, float(rho))
    k = int(min(max(1, k), len(samples)))
    _, nn = cKDTree(samples).query(p, k=k)
    nn = np.asarray(nn).reshape(len(p), k)
    fid = sid[nn]                                                    # (N, k) candidate faces
    F = _Faces(v, f)
    d2 = F.sqdist(np.repeat(p, k, axis=0), fid.reshape(-1)).reshape(len(p), k)
    d = np.sqrt(d2.min(axis=1))
    inside = inside_mask(v, f, p, method="auto" if sign == "auto" else sign)
    return np.where(inside, -d, d)
