"""The hand as the grasp optimiser sees it: contact zones (:func:`hand_zones`), a reduced model
posing only a vertex subset (:func:`reduced_model`) and a differentiable round-cone proxy of the
posed hand (:class:`HandProxy`) that catches thin walls between the hand's vertices."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hoi_core.geometry.mesh import vertex_normals as _vertex_normals
from hoi_core.grasp import quality as Q
from hoi_core.hand import skeleton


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


def farthest_points(points: np.ndarray, k: int, first: int = 0) -> np.ndarray:
    """Indices of ``k`` of ``points`` (N,3) chosen by farthest-point sampling from ``first``: each
    next point is the one farthest from those already chosen (an even spread; deterministic)."""
    P = np.asarray(points, np.float64)
    x, y, z = (np.ascontiguousarray(P[:, i]) for i in range(3))
    d = (x - x[first]) ** 2 + (y - y[first]) ** 2 + (z - z[first]) ** 2  # squared distances
    k = min(int(k), len(P))
    out = np.empty(k, np.int64)
    out[0] = first
    t, u = np.empty_like(d), np.empty_like(d)
    for i in range(1, k):
        j = int(d.argmax())
        out[i] = j
        np.subtract(x, x[j], out=t)
        np.multiply(t, t, out=u)
        np.subtract(y, y[j], out=t)
        u += t * t
        np.subtract(z, z[j], out=t)
        u += t * t
        np.minimum(d, u, out=d)
    return out


def object_points(vertices, faces, n: int = 1500, seed=0, oversample: int = 3) -> np.ndarray:
    """``n`` points spread evenly over the object's surface (object frame), for the hand-proxy
    penetration term: ``oversample * n`` seeded area-weighted samples
    (:func:`hoi_core.geometry.sampling.sample_surface`) thinned to exactly ``n`` by farthest-point
    sampling. Deterministic for a given seed."""
    from hoi_core.geometry.sampling import sample_surface

    pts = sample_surface(vertices, faces, int(oversample) * int(n), seed=seed)
    return pts[farthest_points(pts, n)]


def reduced_model(model, zones: HandZones, n_points: int = 900, seed: int = 0):
    """A hand model posing only a subset of the vertices (the contact zones, the fingertip
    vertices and ~``n_points`` spread evenly by farthest-point sampling), for fast optimisation.

    Returns (model_sub, zones_sub): the same class built from the sliced arrays, so the subset
    vertices are exactly those of the full model; zone indices refer to the subset.
    """
    arrays = model.arrays
    V = np.asarray(arrays["template"], np.float64)
    keep = set(int(i) for ix in zones.zones.values() for i in ix) | set(int(i) for i in arrays["tips"])
    rng = np.random.default_rng(seed)
    fps = farthest_points(V, n_points, first=int(rng.integers(len(V))))
    idx = np.array(sorted(keep | set(int(i) for i in fps)), dtype=np.int64)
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
