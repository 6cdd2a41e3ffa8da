"""Grasp synthesis for any closed object mesh with the hand model (no dataset, no GraspIt).

Pipeline of :func:`synthesize_grasps` (object frame ``o`` throughout, metres):

1. **Object SDF grid** (:class:`~hoi_core.grasp.sdf_grid.ObjectSDF`), exact near the surface,
   read by trilinear interpolation in torch.
2. **Initialisations** (:func:`initial_candidates`), two families: *wrap* — a surface point,
   the palm put 1-3 cm out along the normal facing the object, the fingers turned about the
   normal (most often across the longest principal axis), a partly opened preset ("power",
   "tripod", "pinch", "spread"); *support* — the palm under the object facing against gravity
   (-z of the object frame) near the vertical through the centre of mass, the power preset, so
   that the object rests on the palm and the fingers wrap its sides.
3. **Optimisation** of articulation, global orientation and translation of all candidates as one
   batch with Adam, minimising the iHOI / G-HOP refinement objective:
   - contact: each contact zone (the five fingertip pads, the palm centre; the middle
     phalanges weakly) is pulled to the surface — a soft minimum of the SDF over the zone's
     vertices, penalised where positive (the iHOI contact term with a global reach);
   - penetration: Σ max(-SDF(x), 0) over all hand vertices (iHOI / G-HOP), plus its square;
   - opposition: the object normals at the fingers' contact points should cancel (a force-closure
     surrogate: |Σ c_i n_i| over the zones in contact), so the grasp can hold the object;
   - joint limits (:func:`hoi_core.hand.limits.penalty`) and a small pull toward the preset.
   - support (support candidates): some zone in contact where the object normal points along
     gravity (the hand pushes the object up there).
   The pose is projected onto the joint limits at the end.
4. **Evaluation** of every candidate with exact distances (:mod:`hoi_core.grasp.quality`),
   **simulation** (pybullet, the hand as convex pieces) of the statically valid ones best first
   until ``n`` hold the object, a new round of candidates (up to 3) only when none does, then a
   **ranking** (all goals passed first, then the static goals, then simulation displacement,
   penetration and contact) and a **diverse selection** (no two selected grasps with wrists
   closer than 1.5 cm and 25°).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from hoi_core.grasp import quality as Q
from hoi_core.geometry.mesh import vertex_normals as _vertex_normals
from hoi_core.grasp.sdf_grid import ObjectSDF
from hoi_core.hand import skeleton
from hoi_core.hand import limits as hand_limits
from hoi_core.hand.poses import PRESETS

INIT_PRESETS = ("power", "tripod", "pinch", "spread")


@dataclass
class Grasp:
    """One grasp: hand parameters in the object frame ``o`` (the hand posed on the mesh as given)."""

    global_orient: np.ndarray  # (3,) axis-angle
    hand_pose: np.ndarray  # (45,) axis-angle
    betas: np.ndarray  # (10,)
    transl: np.ndarray  # (3,)
    quality: dict[str, Any]
    vertices: np.ndarray  # (V,3) hand vertices in the object frame
    joints: np.ndarray  # (21,3) manopth order, object frame
    oTh: np.ndarray  # (4,4) hand (wrist) frame -> object frame
    side: str = "right"
    rank: int = 0
    init: str = ""
    hand_model: str = "builtin"

    def params(self) -> dict:
        """JSON-serialisable hand parameters (object frame)."""
        return {
            "model": self.hand_model, "side": self.side, "frame": "o",
            "global_orient": [float(x) for x in self.global_orient],
            "hand_pose": [float(x) for x in self.hand_pose],
            "betas": [float(x) for x in self.betas],
            "transl": [float(x) for x in self.transl],
            "oTh": np.asarray(self.oTh, float).tolist(),
            "joints_o": np.asarray(self.joints, float).tolist(),
            "rank": self.rank, "init": self.init,
        }


@dataclass
class HandZones:
    """Vertex sets of the hand used by the objective and the metrics."""

    labels: np.ndarray  # (V,) part (joint) of each vertex
    zones: dict[str, np.ndarray] = field(default_factory=dict)  # name -> vertex indices
    palm_centre: np.ndarray = None  # (3,) rest-pose palm surface centre (hand frame)


def hand_zones(model) -> HandZones:
    """Contact zones of a hand model: fingertip pads, middle phalanges, palm centre."""
    arrays = model.arrays
    V = np.asarray(arrays["template"], np.float64)
    Fc = np.asarray(getattr(model, "faces_closed", model.faces))
    W = np.asarray(arrays["weights"])
    mirror = np.array([1.0, -1.0, 1.0]) if model.side == "left" else np.ones(3)
    Vr = V * mirror  # zones are found on the right-hand geometry, indices are the same
    Fr = Fc if model.side == "right" else Fc[:, ::-1]
    n = _vertex_normals(Vr, Fr)
    labels = Q.part_labels(W)
    A = skeleton.anatomical_axes()
    zones = {}
    for name, idx in skeleton.FINGERS.items():
        for seg, tag in ((2, "tip"), (1, "mid")):
            j = idx[seg]
            palmar = -A[j][:, 1]
            cand = np.nonzero(labels == j)[0]
            if len(cand) == 0:
                continue
            dots = n[cand] @ palmar
            sel = cand[dots > 0.35]
            if tag == "tip":  # the distal half of the distal phalanx
                J = np.asarray(arrays["joints_template"]) * mirror
                d = (Vr[sel] - J[j]) @ (A[j][:, 2])
                sel = sel[d > np.quantile(d, 0.35)] if len(sel) > 8 else sel
            zones[f"{name}_{tag}"] = sel if len(sel) else cand
    palm = np.nonzero(labels == 0)[0]
    x = Vr[palm, 0]
    sel = palm[(n[palm] @ np.array([0, 0, -1.0]) > 0.7) & (x > 0.025) & (x < 0.08) & (np.abs(Vr[palm, 1]) < 0.03)]
    zones["palm"] = sel
    centre = Vr[sel].mean(0) * mirror
    return HandZones(labels=labels, zones=zones, palm_centre=centre)


def _rotmat_to_axis_angle(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _axis_angle_to_rotmat(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(r).as_matrix()


def _random_perp(n: np.ndarray, rng) -> np.ndarray:
    a = rng.normal(size=3)
    a -= n * (a @ n)
    return a / (np.linalg.norm(a) + 1e-12)


def _frame(x_dir: np.ndarray, z_dir: np.ndarray) -> np.ndarray:
    """Rotation whose columns are the hand axes: +z along ``z_dir``, +x along ``x_dir`` made
    orthogonal to it."""
    z = z_dir / np.linalg.norm(z_dir)
    x = x_dir - z * (x_dir @ z)
    x = x / (np.linalg.norm(x) + 1e-12)
    return np.stack([x, np.cross(z, x), z], 1)


def initial_candidates(obj_v, obj_f, zones: HandZones, model, B: int, rng: np.random.Generator,
                       side: str, support_frac: float = 0.4, gravity=(0.0, 0.0, -1.0)):
    """B initial (global_orient, transl, hand_pose, preset name, approach normal, family).

    Two families:

    - ``"wrap"``: an area-weighted surface point (upward-facing preferred: the table is under the
      object) with the palm put along the normal facing the object, the fingers across the longest
      principal axis (most often for elongated objects, else a random roll), presets in turn;
    - ``"support"`` (a fraction ``support_frac``): the palm under the object, facing against
      gravity (tilted up to ~25°), at a downward-facing surface point near the vertical through the
      centre of mass, fingers across (or along) the horizontal principal axis, the power preset.
      The object then rests on the palm and the curled fingers wrap its sides, which holds flat,
      round and open objects (phones, remotes, balls, bowls, jars) that slide out of a side grasp
      held by friction only.
    """
    import trimesh

    m = trimesh.Trimesh(obj_v, obj_f, process=False)
    g = np.asarray(gravity, np.float64)
    g = g / np.linalg.norm(g)
    n_sup = round(B * support_frac)
    n_wrap = B - n_sup
    pts, fi = trimesh.sample.sample_surface(m, max(B, 1) * 8, seed=int(rng.integers(2**31)))
    normals = m.face_normals[fi]
    c = obj_v.mean(0)
    try:
        com = np.asarray(m.center_mass) if m.is_volume else c
    except Exception:  # noqa: BLE001 - a degenerate mesh: the vertex mean will do
        com = c
    evals, evecs = np.linalg.eigh(np.cov((obj_v - c).T))
    long_axis = evecs[:, -1]
    elong = evals[-1] / max(evals[-2], 1e-12)
    # horizontal principal axis (for the support family)
    cov_h = np.cov((obj_v - c).T)
    P = np.eye(3) - np.outer(g, g)
    ev_h, evec_h = np.linalg.eigh(P @ cov_h @ P)
    long_h = evec_h[:, -1]
    elong_h = ev_h[-1] / max(ev_h[-2], 1e-12)
    go, tr, names, nrms, fam = [], [], [], [], []
    # --- wrap family: prefer points the hand can reach from above/side (not table-side)
    ok = normals @ (-g) > -0.5
    order = np.concatenate([np.nonzero(ok)[0], np.nonzero(~ok)[0]])
    wp, wn = pts[order][:max(n_wrap, 1) * 2], normals[order][:max(n_wrap, 1) * 2]
    pick = rng.choice(len(wp), size=n_wrap, replace=len(wp) < n_wrap) if n_wrap else []
    for k, b in enumerate(pick):
        nrm = wn[b]
        if rng.uniform() < (0.75 if elong > 1.5 else 0.3):
            f = np.cross(long_axis, nrm)  # fingers across the long axis
            if np.linalg.norm(f) < 0.3:
                f = _random_perp(nrm, rng)
            f = f / np.linalg.norm(f) * (1 if rng.uniform() < 0.5 else -1)
            ang = rng.normal(0, 0.25)  # jitter about the normal
            f = f * math.cos(ang) + np.cross(nrm, f) * math.sin(ang)
        else:
            f = _random_perp(nrm, rng)
        R = _frame(f, nrm)  # back of the hand away from the object: the palm (-z) faces it
        name = INIT_PRESETS[k % len(INIT_PRESETS)]
        target = wp[b] + nrm * rng.uniform(0.012, 0.03)
        go.append(R), tr.append(target), nrms.append(nrm), names.append(name), fam.append("wrap")
    # --- support family: downward-facing points near the vertical through the centre of mass
    if n_sup:
        down = normals @ g > 0.3
        if not down.any():
            down = normals @ g > -0.2
        dp, dn = pts[down], normals[down]
        if len(dp) == 0:
            dp, dn = pts, normals
        rel = dp - com
        horiz = np.linalg.norm(rel - np.outer(rel @ g, g), axis=1)
        scale = max(0.3 * float(np.sqrt(max(ev_h[-1], 1e-12))), 0.01)
        w = np.exp(-0.5 * (horiz / scale) ** 2) * np.clip(dn @ g, 0.05, None)
        pick = rng.choice(len(dp), size=n_sup, replace=True, p=w / w.sum())
        for k, b in enumerate(pick):
            # palm normal against gravity, tilted toward the surface normal and a random direction
            up = -g + 0.5 * (-dn[b] - (-g)) + rng.normal(0, 0.2, 3)
            zdir = -up  # the back of the hand points down, the palm up
            if elong_h > 1.6 and rng.uniform() < 0.8:
                f = np.cross(long_h, g) if rng.uniform() < 0.6 else long_h.copy()
            else:
                f = _random_perp(g, rng)
            f = f * (1 if rng.uniform() < 0.5 else -1)
            R = _frame(f, zdir)
            nrm = R[:, 2]  # the approach line: the palm moves along -z of the hand
            target = dp[b] + nrm * rng.uniform(0.008, 0.02)
            go.append(R), tr.append(target), nrms.append(nrm), names.append("power"), fam.append("support")
    out_go, out_tr, out_hp = [], [], []
    for R, target, name in zip(go, tr, names):
        pose = PRESETS[name].copy()
        if side == "left":
            pose = hand_limits.mirror_pose(pose)
        out_go.append(_rotmat_to_axis_angle(R))
        out_tr.append(target - R @ zones.palm_centre)
        out_hp.append(pose)
    return np.array(out_go), np.array(out_tr), np.array(out_hp), names, np.array(nrms), fam


def reduced_model(model, zones: HandZones, n_points: int = 900, seed: int = 0):
    """A hand model posing only a subset of the vertices (the contact zones, the fingertip
    vertices and ~``n_points`` spread evenly by farthest-point sampling), for fast optimisation.

    Returns (model_sub, zones_sub): the same class built from the sliced arrays, so the subset
    vertices are exactly those of the full model; zone indices refer to the subset.
    """
    arrays = model.arrays
    V = np.asarray(arrays["template"], np.float64)
    keep = set(int(i) for ix in zones.zones.values() for i in ix) | set(int(i) for i in arrays["tips"])
    # farthest point sampling
    rng = np.random.default_rng(seed)
    first = int(rng.integers(len(V)))
    d = np.linalg.norm(V - V[first], axis=1)
    fps = [first]
    for _ in range(n_points - 1):
        k = int(np.argmax(d))
        fps.append(k)
        d = np.minimum(d, np.linalg.norm(V - V[k], axis=1))
    idx = np.array(sorted(keep | set(fps)), dtype=np.int64)
    pos = -np.ones(len(V), dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    sub = dict(arrays)
    for k in ("template", "weights", "shapedirs", "posedirs"):
        if k in arrays and arrays[k] is not None:
            sub[k] = np.asarray(arrays[k])[idx]
    sub["tips"] = pos[np.asarray(arrays["tips"])]
    sub["faces"] = np.array([[0, 1, 2]], dtype=np.int64)
    sub.pop("faces_closed", None)
    sub_model = type(model)(sub, name=getattr(model, "name", "hand"))
    zsub = HandZones(labels=zones.labels[idx], zones={k: pos[v] for k, v in zones.zones.items()},
                     palm_centre=zones.palm_centre)
    return sub_model, zsub


def preclose(sdf: ObjectSDF, model, zones: HandZones, go, tr, hp, betas, normals,
             closures=(0.15, 0.29, 0.43, 0.57, 0.72, 0.86, 1.0), offsets=(-0.004, 0.0, 0.008, 0.018, 0.03)):
    """Grid search per candidate over the hand closure (the preset pose ``hp`` scaled by c) and the palm
    distance along the approach normal; keeps the combination whose contact zones are closest
    to the surface without penetrating. Returns new (transl, hand_pose)."""
    B = len(go)
    combos = [(a, d) for a in closures for d in offsets]
    K = len(combos)
    hp_all = np.concatenate([hp * c for c, _ in combos])  # hp: the full presets
    tr_all = np.concatenate([tr + normals * d for _, d in combos])
    go_all = np.tile(go, (K, 1))
    be_all = np.tile(betas, (K, 1))
    with torch.no_grad():
        V = model(global_orient=torch.tensor(go_all, dtype=torch.float32),
                  hand_pose=torch.tensor(hp_all, dtype=torch.float32),
                  betas=torch.tensor(be_all, dtype=torch.float32),
                  transl=torch.tensor(tr_all, dtype=torch.float32)).vertices
        s = sdf(V)
        tips = [ix for k, ix in zones.zones.items() if k.endswith("_tip") or k == "palm"]
        zd = torch.stack([s[:, torch.as_tensor(ix)].min(1).values for ix in tips], 1)
        cost = torch.relu(zd).sum(1) + 20.0 * torch.relu(-s - 0.001).sum(1) / 50.0
    cost = cost.view(K, B).numpy()
    best = cost.argmin(0)
    sel = best * B + np.arange(B)
    return tr_all[sel], hp_all[sel]


class HandProxy:
    """The hand as round cones (finger segments, thenar) and a rounded box (palm) in each part's
    rest frame: a cheap, differentiable signed distance of the *posed* hand at object points.

    Vertex-based penetration (object SDF at hand vertices) cannot see a thin wall (a mug's) that
    slices through a finger between its vertices; this proxy catches it from the object's side.
    For the built-in hand the shapes are those the hand surface was built from
    (:mod:`hoi_core.hand.skeleton`); for other models (MANO) the cones run between the model's
    own rest joints and fingertip vertices with the built-in radii.
    """

    def __init__(self, model):
        segs = skeleton.segments()
        mirror = np.array([1.0, -1.0, 1.0]) if model.side == "left" else np.ones(3)
        if getattr(model, "name", "") == "builtin":
            ends = {j: (a * mirror, b * mirror) for j, (a, b, _ra, _rb) in segs.items()}
        else:
            J = np.asarray(model.arrays["joints_template"], np.float64)
            T = np.asarray(model.arrays["template"], np.float64)
            tipv = T[np.asarray(model.arrays["tips"])]
            ends = {}
            for fi, name in enumerate(skeleton.TIP_ORDER):
                idx = skeleton.FINGERS[name]
                pts = [J[idx[0]], J[idx[1]], J[idx[2]], tipv[fi]]
                for k in range(3):
                    ends[idx[k]] = (pts[k], pts[k + 1])
        js = sorted(ends)
        self.part = torch.tensor(js + [13], dtype=torch.long)
        a = [ends[j][0] for j in js]
        b = [ends[j][1] for j in js]
        ra = [segs[j][2] for j in js]
        rb = [segs[j][3] for j in js]
        # thenar eminence on the thumb metacarpal
        a13, b13 = ends[13]
        a.append(a13 - 0.004 * (b13 - a13) / np.linalg.norm(b13 - a13))
        b.append(b13)
        ra.append(0.0150)
        rb.append(segs[13][3] + 0.0005)
        f = lambda x: torch.tensor(np.array(x), dtype=torch.float32)  # noqa: E731
        self.a, self.b, self.ra, self.rb = f(a), f(b), f(ra), f(rb)
        self.box_c = f(np.array([0.041, -0.005, -0.004]) * mirror)
        self.box_h = f([0.040, 0.036, 0.0125])
        self.box_r = 0.010

    def __call__(self, transforms: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Signed distance (B,N) of points (N,3) (object frame) to the hands posed by
        ``transforms`` (B,16,4,4) (rest-relative joint transforms from the hand model)."""
        R = transforms[:, :, :3, :3]
        t = transforms[:, :, :3, 3]
        # points in each part's rest frame: R^T (p - t)
        rel = points[None, None] - t[:, :, None]  # (B,16,N,3)
        prest = torch.einsum("bjki,bjnk->bjni", R, rel)
        pc = prest[:, self.part]  # (B,P,N,3)
        ba = (self.b - self.a)[None, :, None]
        pa = pc - self.a[None, :, None]
        tt = ((pa * ba).sum(-1) / (ba * ba).sum(-1)).clamp(0, 1)
        d_c = (pa - tt[..., None] * ba).norm(dim=-1) - (self.ra[None, :, None] + tt * (self.rb - self.ra)[None, :, None])
        q = (prest[:, 0] - self.box_c).abs() - (self.box_h - self.box_r)
        d_b = q.clamp(min=0).norm(dim=-1) + q.max(-1).values.clamp(max=0) - self.box_r
        return torch.minimum(d_c.min(1).values, d_b)


def _softmin(x: torch.Tensor, tau: float, dim: int = -1) -> torch.Tensor:
    return -tau * torch.logsumexp(-x / tau, dim=dim)


class _Adam:
    """Adam with per-group rates (the update of torch.optim.Adam without its import cost: the
    first torch.optim optimiser imports torch._dynamo, ~2 s per process)."""

    def __init__(self, groups, betas=(0.9, 0.999), eps=1e-8):
        self.groups = [(list(ps), lr) for ps, lr in groups]
        self.b1, self.b2, self.eps = betas[0], betas[1], eps
        self.m = [[torch.zeros_like(p) for p in ps] for ps, _ in self.groups]
        self.v = [[torch.zeros_like(p) for p in ps] for ps, _ in self.groups]
        self.t = 0

    @torch.no_grad()
    def step(self, scale: float = 1.0):
        self.t += 1
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
        for (ps, lr), ms, vs in zip(self.groups, self.m, self.v):
            for p, m, v in zip(ps, ms, vs):
                if p.grad is None:
                    continue
                m.mul_(self.b1).add_(p.grad, alpha=1 - self.b1)
                v.mul_(self.b2).addcmul_(p.grad, p.grad, value=1 - self.b2)
                p.sub_(lr * scale * (m / c1) / ((v / c2).sqrt() + self.eps))
                p.grad = None


def optimise(sdf: ObjectSDF, model, zones: HandZones, go, tr, hp, betas, iters: int = 200,
             side: str = "right", lr: float = 1.0, squeeze: float = 0.001, opp: float = 2.0,
             proxy: HandProxy | None = None, obj_points: np.ndarray | None = None,
             support=None, gravity=(0.0, 0.0, -1.0), tol: float = 2e-3):
    """Adam on (global_orient, transl, hand_pose) of the B candidates; returns (global_orient, transl,
    hand_pose) as numpy arrays and the number of iterations run.

    support: (B,) weight of the support term per candidate (0: none): the contact normals of the
    object should face against gravity somewhere (a zone in contact whose object normal points
    along gravity, i.e. the hand pushes the object up there), the condition for holding an object
    without relying on squeezing friction alone. Weighted by the zones' contact weights, soft
    maximum over the zones; penalised below 0.5.

    Stops early when the total objective improved by less than ``tol`` (relative) over the last
    15% of the steps (at least 8), after half of them.
    """
    dt = torch.float32
    go = torch.tensor(go, dtype=dt, requires_grad=True)
    tr = torch.tensor(tr, dtype=dt, requires_grad=True)
    hp0 = torch.tensor(hp, dtype=dt)
    hp = hp0.clone().requires_grad_(True)
    be = torch.tensor(betas, dtype=dt)
    B = go.shape[0]
    opt = _Adam([([tr], 2.5e-3 * lr), ([go], 0.03 * lr), ([hp], 0.05 * lr)])
    names = list(zones.zones)
    zidx = [torch.as_tensor(zones.zones[k]) for k in names]
    zw = torch.tensor([2.0 if k.startswith("thumb_tip") else 1.5 if k.endswith("_tip")
                       else 0.6 if k == "palm" else 0.3 for k in names], dtype=dt)
    opp_w = torch.tensor([1.5 if k.endswith("_tip") else 1.0 if k == "palm" else 0.5 for k in names], dtype=dt)
    P = None if obj_points is None else torch.tensor(obj_points, dtype=dt)
    sup_w = torch.zeros(B, dtype=dt) if support is None else torch.as_tensor(np.asarray(support, float), dtype=dt)
    gdir = torch.tensor(np.asarray(gravity, float) / np.linalg.norm(gravity), dtype=dt)
    window = max(8, int(0.15 * iters))
    hist = []
    for it in range(iters):
        out = model(global_orient=go, hand_pose=hp, betas=be, transl=tr)
        V = out.vertices
        s = sdf(V)  # (B,V)
        # penetration beyond a small squeeze depth (the contacts must press a little so that
        # friction can hold the object in simulation)
        pen = torch.relu(-s - squeeze)
        l_pen = pen.sum(1) * 3.0 + (pen * 1000.0).pow(2).sum(1) * 1e-3
        zd = torch.stack([_softmin(s[:, ix], 0.002) for ix in zidx], 1)  # (B,Z)
        reach = min(1.0, 0.3 + it / (0.5 * iters))  # ease the pull in at the start
        l_con = (torch.relu(zd + 0.8 * squeeze) * zw).sum(1) * 20.0 * reach
        # opposition: normals at the zones' closest points should cancel
        zp = torch.stack([(torch.softmax(-s[:, ix] / 0.002, 1)[..., None] * V[:, ix]).sum(1) for ix in zidx], 1)
        nz = sdf.normals(zp)  # (B,Z,3)
        cw = torch.exp(-torch.relu(zd) / 0.005) * opp_w
        l_opp = (cw[..., None] * nz).sum(1).norm(dim=-1) / (cw.sum(1) + 1e-6) * opp
        # support: some contact where the object's normal points along gravity
        sup = _softmin(-(cw / opp_w) * (nz @ gdir), 0.05, dim=1).neg()  # soft max over the zones
        l_sup = torch.relu(0.5 - sup) * sup_w
        if proxy is not None and obj_points is not None:
            dh = proxy(out.transforms, P)  # object surface points inside the hand proxy
            pin = torch.relu(-dh - 0.0015)
            l_pen = l_pen + pin.sum(1) * 3.0 + (pin * 1000.0).pow(2).sum(1) * 1e-3
        l_lim = hand_limits.penalty(hp, side=side) * 5.0
        l_prior = ((hp - hp0) ** 2).sum(1) * 0.002
        loss = (l_pen + l_con + l_opp + l_sup + l_lim + l_prior).sum()
        loss.backward()
        # cosine decay of every group's rate to 5% of its start
        opt.step(0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * it / max(iters, 1))))
        hist.append(float(loss.detach()))
        if it >= iters // 2 and len(hist) > window:
            old = hist[-1 - window]
            if old - hist[-1] < tol * abs(old):
                break
    with torch.no_grad():
        hp_c = hand_limits.clamp(hp.detach(), side=side)
    n_done = it + 1 if iters else 0
    return (go.detach().numpy().astype(np.float64), tr.detach().numpy().astype(np.float64),
            hp_c.numpy().astype(np.float64), n_done)


_SIM_PIECES: dict = {}


def sim_pieces_key(model, zones: HandZones) -> str:
    """Identity of the hand geometry the simulation pieces are computed from."""
    import hashlib

    tv = np.ascontiguousarray(model.arrays["template"], np.float64)
    fc = np.ascontiguousarray(getattr(model, "faces_closed", model.faces), np.int64)
    return hashlib.sha1(tv.tobytes() + fc.tobytes() + zones.labels.astype(np.int64).tobytes()).hexdigest()


def _sim_pieces(model, zones: HandZones) -> np.ndarray:
    """(V,) convex piece of each hand vertex for the simulation (cached per hand geometry and
    process; :mod:`hoi_core.grasp.library` also keeps them on disk)."""
    key = sim_pieces_key(model, zones)
    if key not in _SIM_PIECES:
        pose = PRESETS["power"][None]
        if getattr(model, "side", "right") == "left":
            pose = hand_limits.mirror_pose(pose)
        with torch.no_grad():
            pv = model(hand_pose=torch.tensor(pose, dtype=torch.float32)).vertices[0].numpy().astype(np.float64)
            rest = model().vertices[0].numpy().astype(np.float64)
        fc = np.ascontiguousarray(getattr(model, "faces_closed", model.faces), np.int64)
        _SIM_PIECES[key] = Q.hand_clusters(zones.labels, np.stack([rest, pv]), fc)
    return _SIM_PIECES[key]


def _oTh(model, go, betas, tr):
    """4x4 hand (wrist) frame -> object frame for one grasp: rotation about the wrist joint."""
    with torch.no_grad():
        J0 = model.rest_joints(torch.tensor(betas[None], dtype=torch.float32))[0, 0].numpy().astype(np.float64)
    R = _axis_angle_to_rotmat(go)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = J0 + tr - R @ J0
    return T


def _back_off(hv, hand_f, labels, ov, of, sdf, q, tries: int = 3):
    """A grasp that misses only the penetration goal by a little (up to twice it) is moved out of
    the object along the outward normal at its deepest vertex by the excess (+0.1 mm), up to
    ``tries`` times; the move is kept only when the grasp then passes the static goals. Returns
    the translation (object frame) and the grasp's static quality."""
    goal = Q.GOALS["max_penetration_mm"]
    shift, q0 = np.zeros(3), q
    if Q.passes(q, with_sim=False) or not goal < q["max_penetration_mm"] <= 2 * goal:
        return shift, q
    s = Q.exact_sdf(hv, ov, of)
    for _ in range(tries):
        k = int(np.argmin(s))
        n = sdf.normals(torch.tensor(hv[k] + shift, dtype=torch.float32)).numpy().astype(np.float64)
        step = (max(-s[k], 0.0) - goal * 1e-3 + 1e-4) * n
        trial = shift + step
        q2 = Q.static_quality(hv + trial, hand_f, labels, ov, of, volume=False)
        if Q.passes(q2, with_sim=False):
            return trial, q2
        if q2["max_penetration_mm"] >= q["max_penetration_mm"]:
            break
        shift, q = trial, q2
        s = Q.exact_sdf(hv + shift, ov, of)
    return np.zeros(3), q0


def _rank_key(q):
    return (
        Q.passes(q, with_sim=True) and "sim_displacement_cm" in q,
        Q.passes(q, with_sim=False),
        -min(q.get("sim_displacement_cm", 1e3), 1e3) if Q.passes(q, with_sim=False) else 0.0,
        -max(q["max_penetration_mm"] - 1.0, 0.0),
        q["n_contact_regions"],
        -q["min_distance_mm"],
    )


def synthesize_grasps(object_mesh, n: int = 5, rng=None, hand_model=None, fast: bool = False,
                      side: str = "right", betas=None, n_candidates: int | None = None,
                      iters: int | None = None, simulate: bool = True, verbose: bool = False,
                      threads: int | None = 1, max_rounds: int | None = None,
                      support_frac: float = 0.4, sim_object=None, volume: bool = True, proposals=None) -> list:
    """Synthesise ``n`` diverse, ranked grasps of a closed object mesh.

    object_mesh: an :class:`~hoi_core.objects.ObjectMesh`, a trimesh.Trimesh or a (vertices, faces)
    pair, in metres (object frame ``o``). rng: ``numpy.random.Generator`` or int seed.
    hand_model: a :class:`hoi_core.hand.HandModel` (default: the built-in hand of ``side``).
    fast: fewer candidates and iterations (tests, previews). Returns a list of :class:`Grasp`,
    best first; each has its quality figures (see :mod:`hoi_core.grasp.quality`), and
    ``quality["seconds_per_grasp"]`` = the total wall time / n.

    threads: torch intra-op threads during synthesis (default 1: the batch is small, and on a
    shared 2-core machine OpenMP threads spinning against other processes made a step ~8x slower
    with 2 threads than with 1); None keeps torch's setting.

    sim_object: a prebuilt :class:`~hoi_core.grasp.quality.SimObject` of the mesh (the grasp
    library builds it once and stores it); volume: compute ``intersection_volume_cm3`` of the
    returned grasps (~1 s each on a busy 2-core machine; the grasp library leaves it out).

    proposals: another initialisation family, ``proposals(B, rng, round) -> (global_orient (B,3),
    transl (B,3), hand_pose (B,45), names, families)`` in the object frame, used instead of the
    approach-direction candidates and their pre-closing (``hoi grasp --method ghop``:
    :func:`hoi_core.prior.grasp.ghop_proposals`); optimisation, scoring and simulation are unchanged.
    """
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _synthesize(object_mesh, n, rng, hand_model, fast, side, betas, n_candidates, iters,
                           simulate, verbose, max_rounds, support_frac, sim_object, volume, proposals)
    finally:
        torch.set_num_threads(old)


def _synthesize(object_mesh, n, rng, hand_model, fast, side, betas, n_candidates, iters, simulate, verbose,
                max_rounds, support_frac, sim_object=None, volume=True, proposals=None):
    from hoi_core.errors import InputError
    from hoi_core.hand import HandModel

    t0 = time.perf_counter()
    rng = np.random.default_rng(rng)
    if hasattr(object_mesh, "vertices") and hasattr(object_mesh, "faces"):
        ov, of = np.asarray(object_mesh.vertices, np.float64), np.asarray(object_mesh.faces, np.int64)
    else:
        ov, of = (np.asarray(a) for a in object_mesh)
        ov, of = ov.astype(np.float64), of.astype(np.int64)
    if ov.ndim != 2 or ov.shape[1] != 3 or len(of) == 0 or not np.isfinite(ov).all():
        raise InputError("object mesh must have finite (N,3) vertices and at least one face")
    if n < 1:
        raise InputError(f"n must be at least 1, got {n}")
    model = hand_model if hand_model is not None else HandModel.builtin(side)
    side = getattr(model, "side", side)
    zones = hand_zones(model)
    hand_f = np.asarray(getattr(model, "faces_closed", model.faces))
    B = n_candidates or (max(8, 2 * n) if fast else max(10, 2 * n + 4))
    iters = iters if iters is not None else (60 if fast else 100)
    max_rounds = max_rounds if max_rounds is not None else 3
    be = np.zeros((B, 10)) if betas is None else np.broadcast_to(np.asarray(betas, float), (B, 10)).copy()

    sdf = ObjectSDF(ov, of)
    t_sdf = time.perf_counter() - t0
    sub_model, sub_zones = reduced_model(model, zones)
    proxy = HandProxy(model)
    pieces = _sim_pieces(model, zones)
    import trimesh

    obj_pts, _ = trimesh.sample.sample_surface_even(trimesh.Trimesh(ov, of, process=False), 1500,
                                                    seed=int(rng.integers(2**31)))
    sim_obj = (sim_object if sim_object is not None else Q.SimObject(ov, of)) if simulate else None
    GO, TR, HP, BE, HV, HJ, names, quals = [], [], [], [], [], [], [], []
    t_opt = 0.0
    n_iters = []
    n_rounds = 0
    for rnd in range(max_rounds):
        n_rounds += 1
        ta = time.perf_counter()
        frac = support_frac if rnd == 0 else max(support_frac, 0.6)
        if proposals is not None:
            go, tr, hp, nm, fam = proposals(B, rng, rnd)
        else:
            go, tr, hp, nm, nrm, fam = initial_candidates(ov, of, zones, model, B, rng, side, support_frac=frac)
            tr, hp = preclose(sdf, sub_model, sub_zones, go, tr, hp, be, nrm)
        sup_w = np.array([1.0 if f == "support" else 0.0 for f in fam])
        go, tr, hp, n_done = optimise(sdf, sub_model, sub_zones, go, tr, hp, be, iters=iters, side=side,
                              proxy=proxy, obj_points=obj_pts, support=sup_w)
        n_iters.append(n_done)
        t_opt += time.perf_counter() - ta
        with torch.no_grad():
            out = model(global_orient=torch.tensor(go, dtype=torch.float32),
                        hand_pose=torch.tensor(hp, dtype=torch.float32),
                        betas=torch.tensor(be, dtype=torch.float32), transl=torch.tensor(tr, dtype=torch.float32))
        hv = out.vertices.numpy().astype(np.float64)
        hj = out.joints.numpy().astype(np.float64)
        for b in range(B):
            q = Q.static_quality(hv[b], hand_f, zones.labels, ov, of, volume=False)
            shift, q = _back_off(hv[b], hand_f, zones.labels, ov, of, sdf, q)
            GO.append(go[b]), TR.append(tr[b] + shift), HP.append(hp[b]), BE.append(be[b])
            HV.append(hv[b] + shift), HJ.append(hj[b] + shift)
            names.append(f"{fam[b]}:{nm[b]}")
            quals.append(q)
        if not simulate:
            break
        # simulate the statically valid candidates, best first, until n of them hold the object
        order = sorted(range(len(quals)), key=lambda b: _rank_key(quals[b]), reverse=True)
        for b in order:
            if sum(Q.passes(q) and "sim_displacement_cm" in q for q in quals) >= n:
                break
            if Q.passes(quals[b], with_sim=False) and "sim_displacement_cm" not in quals[b]:
                quals[b]["sim_displacement_cm"] = Q.simulation_displacement(
                    sim_obj, HV[b], hand_f, pieces=pieces) * 100.0
        if any(Q.passes(q) and "sim_displacement_cm" in q for q in quals):
            break
    order = sorted(range(len(quals)), key=lambda b: _rank_key(quals[b]), reverse=True)
    # diverse selection
    chosen: list[int] = []
    Rs = [_axis_angle_to_rotmat(g) for g in GO]
    for strict in (True, False):
        for b in order:
            if len(chosen) >= n or b in chosen:
                continue
            if strict and any(np.linalg.norm(HJ[b][0] - HJ[c][0]) < 0.015 and
                              np.degrees(np.arccos(np.clip((np.trace(Rs[b].T @ Rs[c]) - 1) / 2, -1, 1))) < 25
                              for c in chosen):
                continue
            chosen.append(b)
    for b in chosen:
        if simulate and "sim_displacement_cm" not in quals[b]:
            quals[b]["sim_displacement_cm"] = Q.simulation_displacement(sim_obj, HV[b], hand_f, pieces=pieces) * 100.0
        if volume:
            quals[b]["intersection_volume_cm3"] = Q.intersection_volume(HV[b], hand_f, ov, of, sdf=sdf) * 1e6
    if simulate:  # the selection may have changed the order of the simulated ones
        chosen.sort(key=lambda b: _rank_key(quals[b]), reverse=True)
    total = time.perf_counter() - t0
    grasps = []
    for rank, b in enumerate(chosen):
        q = quals[b]
        q["passes_goals"] = Q.passes(q, with_sim=simulate)
        q["seconds_per_grasp"] = total / n
        q["timing_s"] = {"sdf": t_sdf, "optimise": t_opt, "evaluate_and_simulate": total - t_sdf - t_opt}
        q["search"] = {"rounds": n_rounds, "candidates": len(quals), "iters": n_iters,
                       "simulated": sum("sim_displacement_cm" in x for x in quals)}
        grasps.append(Grasp(global_orient=GO[b], hand_pose=HP[b], betas=BE[b], transl=TR[b], quality=q,
                            vertices=HV[b].astype(np.float32), joints=HJ[b], oTh=_oTh(model, GO[b], BE[b], TR[b]),
                            side=side, rank=rank, init=names[b], hand_model=getattr(model, "name", "builtin")))
    if verbose:
        print(f"sdf {t_sdf:.2f}s grid {sdf.shape}, optimise {t_opt:.2f}s ({n_rounds} x {B} x {n_iters}), total {total:.2f}s; "
              f"sim {getattr(sim_obj, 'method', '-')}")
    return grasps
