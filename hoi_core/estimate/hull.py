"""The occlusion-aware visual hull of the held object, on the hand-frame grid.

Frames and conventions (docs: /shared/DESIGN.md): metres; ``wTh`` maps the hand frame ``h`` to the
world, each view's ``cTw`` maps the world to its OpenCV camera (x right, y down, z forward);
pixel (u, v) covers [u, u+1) × [v, v+1). The grid is a :class:`~hoi_core.geometry.grid.GridSpec`
(default ``hand_grid(96)``: 0.32 m cube, cell-centred samples); every array is (R, R, R) in C order
``[i, j, k]`` = (x, y, z), like the project's TSDFs.

Per voxel and view
------------------
The voxel centre is mapped hand → world → camera → pixels (``K · cTw · wTh``, float32, evaluated
separably from the grid's three axes, so no (R³, 3) point array is formed) and projected; the pixel containing the projection is read (``interp="nearest"``, the default; soft
probabilities may be read bilinearly, ``interp="bilinear"``). Behind the camera (z ≤ ``near``) or
outside the image: **no evidence** (the voxel is not "seen" by that view). Otherwise the pixel's
classes (renderer labels: 0 background, 1 hand, 2 object, 3 distractor, 4 table) split into

* ``p_free``: background + table, plus the hand when the voxel lies *in front of* the hand's
  depth at that pixel (``z < hand_depth − hand_margin``, only where a ``hand_depth`` map is given
  and non-zero), plus ``distractor_free`` × distractor;
* ``p_occl`` (an occluder hides the voxel: no information): the hand otherwise, the distractor's
  remaining ``1 − distractor_free``;
* ``p_obj``: the object.

With hard ``labels`` each of these is 0 or 1; with ``probs`` (H, W, 5) they are probabilities.
An occluded voxel is a coin flip, so the per-view log-odds of "not empty" is

    ℓ_v = log((p_obj + ½ p_occl + ε) / (p_free + ½ p_occl + ε)),   ε = 1e-3,

and it is clamped and rescaled per view to the evidence

    e_v = a · max(ℓ_v, −ℓ_max) / ℓ_max   if ℓ_v < 0,    e_v = b · min(ℓ_v, ℓ_max) / ℓ_max   otherwise,

(``ℓ_max`` = 3, i.e. p ≈ 0.95 saturates): a confidently free view contributes −a
(``free_weight``, default 1), a confidently object view +b (``support_weight``, default 0.15), an
occluded view 0. Counts: a view *says free* / *supports* / *is unknown* when p_free / p_obj /
p_occl is the largest of the three (ties: unknown); ``n_free``, ``n_support``, ``n_unknown`` are
these counts (float32; integers for hard labels) and ``n_seen`` the views with evidence.

The hull rule
-------------
``logodds = Σ_v e_v``; a voxel is **occupied** when

    logodds ≥ tau (default 0)   and   n_support ≥ min_support (default 1).

*Holes.* A free pixel inside a hole of the silhouettes — a free region (background/table,
4-connected) of the label image that does not reach the image border, i.e. enclosed by object,
hand or distractor pixels — is what a segmentation false negative inside the object looks like; its
evidence is scaled by ``hole_weight`` (default 0.5). With probabilities the holes are found on
p_background + p_table > 0.5.

With the defaults a single free view (−1) is outvoted only by ≥ 7 supporting views (+0.15 each),
and a single *hole* view (−0.5) by ≥ 4: so one wrong blob inside the object's mask in one view
cannot veto a voxel that the other views see as object (at 5+ views), while two free views always
carve and at 2–4 views any free border-connected view carves. Larger ``support_weight`` tolerates
more at a price in tightness: on ground-truth masks of the first 24 estimate_cpu training frames,
8 views, F@10 0.920 (strict) / 0.915 (default) / 0.879 (``support_weight`` 0.2); 4 views 0.757
for all three. ``free_weight=1, support_weight=0, hole_weight=1`` with ``tau=0`` is the classic
strict hull (any free view carves) — :func:`strict_params`. Voxels seen by no view, or hidden in
every view (occluder or outside), are never occupied (``n_support`` = 0).

Then (in this order): the hand's interior ``hand_inside`` is removed together with every voxel within
``hand_clearance`` (default 4 mm, at least one voxel) of it — the layer around the hand that no view
can carve (it is within ``hand_margin`` of the hand's depth, or behind it) and that otherwise stays
as a shell wherever the object is seen nearby (removing it: F@10 0.85 → 0.92 at 8 views on the same
frames, ground-truth hand); connected components
(26-connectivity) are kept only when they contain *strong* object evidence (a voxel with
``n_support ≥ max(min_support, ½ n_seen)``) and at least ``min_blob_m3`` of volume — the largest
component with strong evidence is always kept, so an object seen at all never vanishes.

Coarse-to-fine (``coarse=f``): the hull is first computed at ``res / f``; fine voxels are evaluated
only inside coarse cells that are occupied or 26-adjacent to one (dilated ``coarse_dilate`` cells),
the others inherit their coarse cell's counts and are never occupied.

Speed (one core, numpy): 96³ × 8 views ≈ 0.2–0.4 s with labels (bench/hull_probe.py prints it).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from hoi_core.errors import InputError
from hoi_core.geometry.grid import DEFAULT_TRUNC, GridSpec, hand_grid
from hoi_core.geometry.transforms import is_rigid

N_CLASSES = 5
BACKGROUND, HAND, OBJECT, DISTRACTOR, TABLE = range(5)
_EPS = 1e-3


@dataclass(frozen=True)
class HullParams:
    """Settings of :func:`occlusion_hull` (see the module docstring for the rule)."""

    free_weight: float = 1.0        # a: evidence of a confidently free view (−a)
    support_weight: float = 0.15    # b: evidence of a confidently object view (+b)
    logodds_max: float = 3.0        # ℓ_max: |log-odds| that saturates a view's evidence
    tau: float = 0.0                # occupied when Σ e_v ≥ tau ...
    min_support: float = 1.0        # ... and n_support ≥ min_support
    hand_margin: float = 0.004      # m: a voxel is in front of the hand when z < depth − margin
    hand_clearance: float = 0.004   # m: also remove voxels this close to the hand's interior (>= 1 voxel)
    distractor_free: float = 0.0    # share of a distractor pixel counted as free (0: unknown)
    hole_weight: float = 0.5        # free evidence of a hole in the silhouettes (enclosed free region)
    near: float = 0.01              # m: voxels closer to a camera than this give no evidence
    interp: str = "nearest"         # "nearest" or "bilinear" (probs only)
    min_blob_m3: float = 5e-7       # components smaller than this (0.5 cm³) are dropped
    keep_components: bool = True    # False: no component filtering
    coarse: int = 1                 # coarse-to-fine factor (1: off)
    coarse_dilate: int = 1          # coarse cells of margin around the coarse hull

    def check(self) -> "HullParams":
        for name in ("free_weight", "support_weight", "logodds_max", "hand_margin", "hand_clearance", "near",
                     "min_blob_m3", "min_support"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"HullParams.{name} must be a finite number >= 0, got {v!r}")
        if self.logodds_max <= 0:
            raise InputError(f"HullParams.logodds_max must be > 0, got {self.logodds_max}")
        if not np.isfinite(self.tau):
            raise InputError(f"HullParams.tau must be finite, got {self.tau}")
        if not 0.0 <= self.hole_weight <= 1.0:
            raise InputError(f"HullParams.hole_weight must be in [0, 1], got {self.hole_weight}")
        if not 0.0 <= self.distractor_free <= 1.0:
            raise InputError(f"HullParams.distractor_free must be in [0, 1], got {self.distractor_free}")
        if self.interp not in ("nearest", "bilinear"):
            raise InputError(f"HullParams.interp must be 'nearest' or 'bilinear', got {self.interp!r}")
        if int(self.coarse) != self.coarse or self.coarse < 1:
            raise InputError(f"HullParams.coarse must be an integer >= 1, got {self.coarse}")
        if int(self.coarse_dilate) != self.coarse_dilate or self.coarse_dilate < 0:
            raise InputError(f"HullParams.coarse_dilate must be an integer >= 0, got {self.coarse_dilate}")
        return self


def strict_params(**kw) -> HullParams:
    """The classic visual hull: any view that says free carves (no robustness to mask errors)."""
    return HullParams(**{"free_weight": 1.0, "support_weight": 0.0, "tau": 0.0, "hole_weight": 1.0, **kw})


@dataclass
class Hull:
    """The hull on ``grid`` (all arrays (R, R, R), C order [i, j, k] = x, y, z; hand frame)."""

    grid: GridSpec
    logodds: np.ndarray       # float32 Σ_v e_v
    n_free: np.ndarray        # float32 views saying free
    n_support: np.ndarray     # float32 views seeing the object
    n_unknown: np.ndarray     # float32 views where an occluder hides the voxel
    n_seen: np.ndarray        # float32 views with evidence (inside the image, in front of the camera)
    occupied: np.ndarray      # bool, the hull
    n_views: int = 0
    params: HullParams = field(default_factory=HullParams)
    hand_inside: np.ndarray | None = None   # bool, the hand's interior given to occlusion_hull
    timings: dict = field(default_factory=dict)

    def fractions(self) -> dict:
        """{"free", "support", "unknown"}: n_x / max(n_seen, 1), and "seen": n_seen / n_views."""
        s = np.maximum(self.n_seen, 1.0)
        return {"free": self.n_free / s, "support": self.n_support / s, "unknown": self.n_unknown / s,
                "seen": self.n_seen / max(self.n_views, 1)}

    def tsdf(self, trunc: float = DEFAULT_TRUNC) -> np.ndarray:
        """Signed distance (m) to the boundary of ``occupied``: negative inside, clamped to ±trunc,
        float32 — the project's TSDF convention (hoi_core.geometry.sdf). The boundary lies halfway
        between an occupied and a free voxel centre; an empty hull is +trunc everywhere."""
        return occupancy_tsdf(self.occupied, self.grid, trunc)

    def smoothed_tsdf(self, smooth: float = 0.0, trunc: float | None = None) -> np.ndarray:
        """:meth:`tsdf` blurred by a Gaussian of ``smooth`` voxels (0: none). Blurring rounds the
        hull's staircase and its over-estimated corners, but would erase parts thinner than about
        two voxels (a knife blade): occupied voxels with no voxel deeper than 1.5 voxels inside the
        hull within 2 voxels (a thin sheet or rod, not the boundary layer of a bulky part) keep their
        unblurred value, so thin parts survive."""
        s = self.tsdf(max(DEFAULT_TRUNC, 3 * self.grid.voxel) if trunc is None else trunc)
        if smooth <= 0 or not self.occupied.any():
            return s
        from scipy import ndimage

        b = ndimage.gaussian_filter(s, smooth, mode="nearest")
        depth = ndimage.distance_transform_edt(self.occupied)
        thin = self.occupied & (ndimage.maximum_filter(depth, size=5) <= 1.5)
        return np.where(thin, np.minimum(b, s), b).astype(np.float32)

    def mesh(self, largest_component: bool = False, smooth: float = 0.0):
        """Marching cubes of :meth:`smoothed_tsdf` (a :class:`~hoi_core.geometry.marching.MeshResult`
        in the hand frame, metres). An empty hull gives an empty result with its reason."""
        from hoi_core.geometry.marching import grid_to_mesh

        return grid_to_mesh(self.smoothed_tsdf(smooth), self.grid, largest_component=largest_component)

    def summary(self) -> dict:
        return {"res": self.grid.res, "n_views": self.n_views, "occupied_voxels": int(self.occupied.sum()),
                "volume_cm3": float(self.occupied.sum() * self.grid.voxel ** 3 * 1e6),
                "params": asdict(self.params), "timings": dict(self.timings)}


def occupancy_tsdf(occupied: np.ndarray, grid: GridSpec, trunc: float = DEFAULT_TRUNC) -> np.ndarray:
    """TSDF (m, negative inside, ±trunc, float32) of a boolean voxel region on ``grid``."""
    from scipy import ndimage

    occ = np.asarray(occupied, dtype=bool)
    if occ.shape != grid.shape:
        raise InputError(f"occupied has shape {occ.shape}, expected {grid.shape}")
    if not (np.isfinite(trunc) and trunc > 0):
        raise InputError(f"trunc must be a positive number, got {trunc}")
    if not occ.any():
        return np.full(grid.shape, trunc, dtype=np.float32)
    if occ.all():
        return np.full(grid.shape, -trunc, dtype=np.float32)
    # only a box around the region can be closer than trunc to its boundary: transform that box
    pad = int(np.ceil(trunc / grid.voxel)) + 2
    nz = np.nonzero(occ)
    box = tuple(slice(max(0, int(a.min()) - pad), min(n, int(a.max()) + pad + 1)) for a, n in zip(nz, occ.shape))
    sub = occ[box]
    d_out = ndimage.distance_transform_edt(~sub)   # outside: distance to the nearest occupied centre
    d_in = ndimage.distance_transform_edt(sub) if not sub.all() else np.full(sub.shape, np.inf)
    s = np.full(grid.shape, trunc, dtype=np.float32)
    s[box] = np.clip(np.where(sub, -(d_in - 0.5), d_out - 0.5) * grid.voxel, -trunc, trunc)
    return s


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------
def _rigid(T, name):
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    if not is_rigid(T):
        raise InputError(f"{name} is not a rigid transform (rotation part not orthonormal)")
    return T


def _check_view(i: int, v) -> dict:
    if not isinstance(v, dict):
        raise InputError(f"views[{i}] must be a dict with K, cTw, width, height and labels or probs")
    for k in ("K", "cTw", "width", "height"):
        if k not in v:
            raise InputError(f"views[{i}]: missing {k!r}")
    K = np.asarray(v["K"], dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"views[{i}]: K must be a finite 3x3 intrinsics matrix with fx, fy > 0")
    T = _rigid(v["cTw"], f"views[{i}].cTw")
    W, H = v["width"], v["height"]
    if int(W) != W or int(H) != H or W < 1 or H < 1:
        raise InputError(f"views[{i}]: width/height must be positive integers, got {W}x{H}")
    W, H = int(W), int(H)
    has_l, has_p = v.get("labels") is not None, v.get("probs") is not None
    if has_l == has_p:
        raise InputError(f"views[{i}]: give exactly one of 'labels' (H,W) or 'probs' (H,W,5)")
    out = {"K": K, "cTw": T, "W": W, "H": H}
    if has_l:
        lab = np.asarray(v["labels"])
        if lab.shape != (H, W):
            raise InputError(f"views[{i}]: labels have shape {lab.shape}, expected {(H, W)} (height, width)")
        if not np.issubdtype(lab.dtype, np.integer):
            raise InputError(f"views[{i}]: labels must be integers, got {lab.dtype}")
        if lab.size and (lab.min() < 0 or lab.max() >= N_CLASSES):
            raise InputError(f"views[{i}]: labels must be in 0..4 (background, hand, object, distractor, "
                             f"table), got {int(lab.min())}..{int(lab.max())}")
        out["labels"] = lab.astype(np.uint8, copy=False)
    else:
        p = np.asarray(v["probs"], dtype=np.float32)
        if p.shape != (H, W, N_CLASSES):
            raise InputError(f"views[{i}]: probs have shape {p.shape}, expected {(H, W, N_CLASSES)}")
        if not np.all(np.isfinite(p)) or p.min() < -1e-4 or p.max() > 1 + 1e-4:
            raise InputError(f"views[{i}]: probs must be finite probabilities in [0, 1]")
        out["probs"] = p
    return out


# ----------------------------------------------------------------------------------------------
# the hull
# ----------------------------------------------------------------------------------------------
def occlusion_hull(views, wTh, grid: GridSpec | None = None, hand_depth=None, hand_inside=None,
                   params: HullParams | None = None) -> Hull:
    """The occlusion-aware visual hull (see the module docstring for the exact rule).

    ``views``: list of dicts ``{"K", "cTw", "width", "height", "labels" (H,W) ints 0..4 | "probs"
    (H,W,5)}``; ``wTh`` (4,4) hand → world; ``grid`` (default ``hand_grid(96)``, hand frame);
    ``hand_depth``: optional list (one per view) of (H,W) planar depth maps of the hand mesh (0 =
    no hand), e.g. :func:`hoi_core.estimate.raycast.render_depth_views`; ``hand_inside``: optional
    (R,R,R) bool, voxels inside the hand mesh (removed from the hull).
    """
    import time

    t0 = time.perf_counter()
    grid = hand_grid(96) if grid is None else grid
    if not isinstance(grid, GridSpec):
        raise InputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    params = (params or HullParams()).check()
    if not isinstance(views, (list, tuple)) or len(views) == 0:
        raise InputError("occlusion_hull: no views given")
    if len(views) > 255:
        raise InputError(f"occlusion_hull: at most 255 views, got {len(views)}")
    vs = [_check_view(i, v) for i, v in enumerate(views)]
    wTh = _rigid(wTh, "wTh")
    if hand_depth is not None:
        if len(hand_depth) != len(vs):
            raise InputError(f"hand_depth: {len(hand_depth)} maps for {len(vs)} views")
        hd = []
        for i, (d, v) in enumerate(zip(hand_depth, vs)):
            if d is None:
                hd.append(None)
                continue
            d = np.asarray(d, dtype=np.float32)
            if d.shape != (v["H"], v["W"]):
                raise InputError(f"hand_depth[{i}] has shape {d.shape}, expected {(v['H'], v['W'])}")
            if not np.all(np.isfinite(d)):
                raise InputError(f"hand_depth[{i}] contains NaN or inf (use 0 for 'no hand')")
            hd.append(d)
        hand_depth = hd
    if hand_inside is not None:
        hand_inside = np.asarray(hand_inside, dtype=bool)
        if hand_inside.shape != grid.shape:
            raise InputError(f"hand_inside has shape {hand_inside.shape}, expected {grid.shape}")
    t_check = time.perf_counter()

    f = int(params.coarse)
    if f > 1 and grid.res % f == 0 and grid.res // f >= 4:
        acc, region = _coarse_to_fine(vs, wTh, grid, hand_depth, params)
    else:
        acc = _accumulate(vs, wTh, grid, hand_depth, params)
        acc = {k: v.reshape(grid.shape) for k, v in acc.items()}
        region = None
    t_acc = time.perf_counter()
    occ = (acc["logodds"] >= params.tau) & (acc["n_support"] >= max(params.min_support, 1e-6))
    if region is not None:
        occ &= region
    if hand_inside is not None:
        occ &= ~hand_inside
        if params.hand_clearance > 0 and hand_inside.any():
            from scipy import ndimage

            reach = max(params.hand_clearance, grid.voxel) * (1 + 1e-6)
            # only a box around the hand can be within reach: transform that box
            pad = int(np.ceil(reach / grid.voxel)) + 1
            nz = np.nonzero(hand_inside)
            box = tuple(slice(max(0, int(a.min()) - pad), min(n, int(a.max()) + pad + 1))
                        for a, n in zip(nz, grid.shape))
            near_hand = np.zeros(grid.shape, bool)
            near_hand[box] = ndimage.distance_transform_edt(~hand_inside[box]) * grid.voxel <= reach
            occ &= ~near_hand
    if params.keep_components and occ.any():
        occ = _filter_components(occ, acc, grid, params)
    t_post = time.perf_counter()
    return Hull(grid=grid, logodds=acc["logodds"], n_free=acc["n_free"], n_support=acc["n_support"],
                n_unknown=acc["n_unknown"], n_seen=acc["n_seen"], occupied=occ, n_views=len(vs),
                params=params, hand_inside=hand_inside, timings={"check_s": t_check - t0, "project_s": t_acc - t_check,
                                        "post_s": t_post - t_acc, "total_s": t_post - t0})


# bit fields of the packed per-voxel counter of the hard-label path (8 bits each, <= 255 views)
_F_FREE, _F_SUP, _F_HAND, _F_DIST, _F_SEEN, _F_HOLE = (np.int64(1) << (8 * k) for k in range(6))


def enclosed_free(free: np.ndarray) -> np.ndarray:
    """(H,W) bool: free pixels whose 4-connected free region does not reach the image border — a hole
    in the silhouette of the object and its occluders, which is what a segmentation false negative
    inside the object looks like."""
    from scipy import ndimage

    lab, n = ndimage.label(free)
    if n == 0:
        return np.zeros_like(free, dtype=bool)
    border = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    outside = np.zeros(n + 1, bool)
    outside[border] = True
    outside[0] = True
    return ~outside[lab]


_CHUNK = 65536   # voxels per pass: bounded temporaries (a 128³ grid never needs (R³,) float64 arrays)


def _chunks(pts):
    """(flat slice, callable giving the chunk's (n,3) rows-or-axes) over a GridSpec or an (N,3) array.
    Grid chunks are slabs of whole i-planes, so each one is computed separably from the axes."""
    if isinstance(pts, GridSpec):
        R = pts.res
        ax = [a.astype(np.float32) for a in pts.axes()]
        step = max(1, _CHUNK // (R * R))
        for i0 in range(0, R, step):
            i1 = min(R, i0 + step)
            yield slice(i0 * R * R, i1 * R * R), ("grid", ax[0][i0:i1], ax[1], ax[2])
    else:
        for s in range(0, len(pts), _CHUNK):
            yield slice(s, min(len(pts), s + _CHUNK)), ("points", pts[s:s + _CHUNK])


def _project(v, A, c, chunk, near):
    """Project one chunk of voxel centres into a view with pixel matrix rows ``A`` (3,3), ``c`` (3,)
    (K · cTh). Returns (pix (n,) intp flat pixel index, H*W where the voxel has no evidence; z (n,)
    float32 camera depth; u, w (n,) float32 continuous pixel coordinates; valid (n,) bool)."""
    W, H = v["W"], v["H"]
    if chunk[0] == "grid":
        xs, ys, zs = chunk[1:]
        rows = []
        for r in range(3):
            q = (A[r, 0] * xs + c[r])[:, None, None] + (A[r, 1] * ys)[None, :, None]
            rows.append((q + (A[r, 2] * zs)[None, None, :]).reshape(-1))
        u, w, z = rows
    else:
        q = chunk[1] @ A.T
        q += c
        u, w, z = (np.ascontiguousarray(q[:, r]) for r in range(3))
    valid = z > np.float32(near)
    inv = np.float32(1.0) / np.where(valid, z, np.float32(1.0))
    u *= inv
    w *= inv
    valid &= (u >= 0) & (u < W) & (w >= 0) & (w < H)
    iu = u.astype(np.int32)          # u >= 0 where valid: truncation is floor
    pix = w.astype(np.int32)
    pix *= np.int32(W)
    pix += iu
    pix = np.where(valid, pix, np.int32(H * W)).astype(np.intp)
    return pix, z, u, w, valid


def _view_tables(v, hd, params: HullParams) -> dict:
    """Per-pixel look-up tables of one view (each with one extra entry for "no evidence")."""
    W, H = v["W"], v["H"]
    margin = np.float32(params.hand_margin)
    out = {}
    if "labels" in v:
        lab = v["labels"].reshape(-1)
        img = np.empty(H * W + 1, np.int64)
        img[:-1] = _LUT[lab]
        img[-1] = 0
        if params.hole_weight != 1.0:
            hole = enclosed_free((v["labels"] == BACKGROUND) | (v["labels"] == TABLE)).reshape(-1)
            img[:-1][hole] += _F_HOLE - _F_FREE
        out["packed"] = img
        if hd is not None:
            # in front of the hand's depth at a hand pixel: free instead of unknown
            dimg = np.full(H * W + 1, -np.inf, np.float32)
            hand_px = (lab == HAND) & (hd.reshape(-1) > 0)
            dimg[:-1][hand_px] = hd.reshape(-1)[hand_px] - margin
            out["hand_front"] = dimg
    else:
        probs = v["probs"]
        ext = np.zeros((N_CLASSES, H * W + 1), np.float32)
        ext[:, :-1] = probs.reshape(-1, N_CLASSES).T
        out["probs"] = ext
        if hd is not None:
            dimg = np.zeros(H * W + 1, np.float32)
            dimg[:-1] = hd.reshape(-1)
            out["depth"] = dimg
        if params.hole_weight != 1.0:
            hole = enclosed_free(probs[..., BACKGROUND] + probs[..., TABLE] > 0.5).reshape(-1)
            wimg = np.ones(H * W + 1, np.float32)
            wimg[:-1][hole] = np.float32(params.hole_weight)
            out["hole_w"] = wimg
    return out


# packed value of each label (0 bg, 1 hand, 2 object, 3 distractor, 4 table)
_LUT = np.array([_F_FREE | _F_SEEN, _F_HAND | _F_SEEN, _F_SUP | _F_SEEN, _F_DIST | _F_SEEN,
                 _F_FREE | _F_SEEN], np.int64)


def _accumulate(vs, wTh, pts, hand_depth, params: HullParams) -> dict:
    """Per-voxel sums over views for ``pts`` (a GridSpec or (N,3) float32 points, hand frame)."""
    N = pts.res ** 3 if isinstance(pts, GridSpec) else len(pts)
    a, b, lmax = np.float32(params.free_weight), np.float32(params.support_weight), np.float32(params.logodds_max)
    df = np.float32(params.distractor_free)
    margin = np.float32(params.hand_margin)
    packed = np.zeros(N, np.int64)           # hard-label views
    logodds = np.zeros(N, np.float32)        # soft views (hard views are added from the counts)
    soft = {k: np.zeros(N, np.float32) for k in ("free", "sup", "unk", "seen")}
    any_soft = False
    for vi, v in enumerate(vs):
        cTh = v["cTw"] @ wTh
        K = v["K"]
        Kf = np.array([[K[0, 0], 0, K[0, 2]], [0, K[1, 1], K[1, 2]], [0, 0, 1]], np.float64)
        A = (Kf @ cTh[:3, :3]).astype(np.float32)
        c = (Kf @ cTh[:3, 3]).astype(np.float32)
        hd = hand_depth[vi] if hand_depth is not None else None
        tab = _view_tables(v, hd, params)
        hard = "labels" in v
        any_soft |= not hard
        for sl, chunk in _chunks(pts):
            pix, z, u, w, valid = _project(v, A, c, chunk, params.near)
            if hard:
                acc = tab["packed"][pix]
                if "hand_front" in tab:
                    acc += (z < tab["hand_front"][pix]) * (_F_FREE - _F_HAND)
                packed[sl] += acc
                continue
            if params.interp == "bilinear":
                pr = _bilinear(v["probs"], u - 0.5, w - 0.5)
                pr[~valid] = 0
                ch = [pr[:, k] for k in range(N_CLASSES)]
            else:
                ch = [tab["probs"][k][pix] for k in range(N_CLASSES)]
            p_hand = ch[HAND]
            p_free = ch[BACKGROUND] + ch[TABLE] + df * ch[DISTRACTOR]
            p_occl = (np.float32(1) - df) * ch[DISTRACTOR]
            if "depth" in tab:
                d = tab["depth"][pix]
                front_h = (d > 0) & (z < d - margin)
                p_free = p_free + np.where(front_h, p_hand, np.float32(0))
                p_occl = p_occl + np.where(front_h, np.float32(0), p_hand)
            else:
                p_occl = p_occl + p_hand
            p_obj = ch[OBJECT]
            e = _soft_evidence(p_obj, p_occl, p_free, a, b, lmax)
            if "hole_w" in tab:
                e = np.where(e < 0, e * tab["hole_w"][pix], e)
            logodds[sl] += np.where(valid, e, np.float32(0))
            top_free = (p_free > p_obj) & (p_free > p_occl)
            top_obj = (p_obj > p_free) & (p_obj > p_occl)
            soft["free"][sl] += top_free
            soft["sup"][sl] += top_obj
            soft["unk"][sl] += valid & ~(top_free | top_obj)
            soft["seen"][sl] += valid
    field = lambda k: ((packed >> np.int64(8 * k)) & np.int64(255)).astype(np.float32)  # noqa: E731
    n_free, n_sup, n_hand, n_dist, n_seen, n_hole = (field(k) for k in range(6))
    e_dist = float(_soft_evidence(np.float32(0), np.float32(1) - df, df, a, b, lmax)) if df > 0 else 0.0
    logodds += -a * n_free - a * np.float32(params.hole_weight) * n_hole + b * n_sup + np.float32(e_dist) * n_dist
    n_free += n_hole
    n_unk = n_hand + n_dist
    if any_soft:
        n_free += soft["free"]
        n_sup += soft["sup"]
        n_unk += soft["unk"]
        n_seen += soft["seen"]
    return {"logodds": logodds.astype(np.float32), "n_free": n_free, "n_support": n_sup,
            "n_unknown": n_unk, "n_seen": n_seen}


def _soft_evidence(p_obj, p_occl, p_free, a, b, lmax):
    """Clamped, rescaled per-view log-odds e_v (module docstring)."""
    half = np.float32(0.5) * p_occl
    l = np.log((p_obj + half + np.float32(_EPS)) / (p_free + half + np.float32(_EPS)))
    l = np.clip(l, -lmax, lmax)
    return np.where(l < 0, a * l / lmax, b * l / lmax).astype(np.float32)


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of img (H, W, C) at continuous pixel-index coordinates (x, y)
    (pixel centres at integers), edge-clamped."""
    H, W = img.shape[:2]
    x0 = np.floor(x).astype(np.int32)
    y0 = np.floor(y).astype(np.int32)
    fx = (x - x0).astype(np.float32)[:, None]
    fy = (y - y0).astype(np.float32)[:, None]
    x0c, x1c = np.clip(x0, 0, W - 1), np.clip(x0 + 1, 0, W - 1)
    y0c, y1c = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    flat = img.reshape(H * W, -1)
    return ((1 - fy) * ((1 - fx) * flat[y0c * W + x0c] + fx * flat[y0c * W + x1c])
            + fy * ((1 - fx) * flat[y1c * W + x0c] + fx * flat[y1c * W + x1c]))


def _coarse_to_fine(vs, wTh, grid: GridSpec, hand_depth, params: HullParams):
    from scipy import ndimage

    f = int(params.coarse)
    cg = grid.with_res(grid.res // f)
    cacc = _accumulate(vs, wTh, cg, hand_depth, params)
    cacc = {k: v.reshape(cg.shape) for k, v in cacc.items()}
    cocc = (cacc["logodds"] >= params.tau) & (cacc["n_support"] >= max(params.min_support, 1e-6))
    if params.coarse_dilate:
        cocc = ndimage.binary_dilation(cocc, structure=np.ones((3, 3, 3), bool),
                                       iterations=int(params.coarse_dilate))
    up = lambda a: np.repeat(np.repeat(np.repeat(a, f, 0), f, 1), f, 2)  # noqa: E731
    acc = {k: up(v) for k, v in cacc.items()}
    region = up(cocc)
    idx = np.nonzero(region.reshape(-1))[0]
    if len(idx):
        P = grid.points(flat=True, dtype=np.float32)[idx]
        facc = _accumulate(vs, wTh, P, hand_depth, params)
        for k, v in facc.items():
            acc[k].reshape(-1)[idx] = v
    return acc, region


def _filter_components(occ, acc, grid: GridSpec, params: HullParams) -> np.ndarray:
    from scipy import ndimage

    lab, n = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    if n == 0:
        return occ
    strong = occ & (acc["n_support"] >= np.maximum(max(params.min_support, 1e-6), 0.5 * acc["n_seen"]))
    sizes = np.bincount(lab.reshape(-1), minlength=n + 1)
    has_strong = np.bincount(lab[strong], minlength=n + 1) > 0
    has_strong[0] = False
    min_vox = params.min_blob_m3 / grid.voxel ** 3
    keep = has_strong & (sizes >= min_vox)
    if has_strong.any() and not keep.any():
        cand = np.where(has_strong, sizes, 0)
        keep[int(np.argmax(cand))] = True
    elif not has_strong.any():
        keep[1:] = False
    keep[0] = False
    return keep[lab]
