"""The project's only metric code: hand/object reconstruction metrics under the published protocols.

Definitions follow /shared/reference/evaluation-protocols.md (§2.1 GF protocol, §2.2 iHOI):

- :func:`chamfer_cm2` — mean squared nearest-neighbour distance GT→pred **plus** pred→GT, on
  ``n`` (30,000) area-weighted surface samples of each mesh, distances in centimetres → cm².
- :func:`fscore` — ``p1 = mean(d_GT→pred < τ)``, ``p2 = mean(d_pred→GT < τ)``,
  ``F = 2·p1·p2 / (p1 + p2 + 1e-7)``, for thresholds in millimetres, keys ``"1mm"``, ``"5mm"``...
- :func:`icp_scale_translation` / :func:`align_gf` — the GF alignment: the predicted hand is
  registered to the GT hand by ICP over a uniform scale and a translation (no rotation);
  :func:`align_hand_frame` is the identity (iHOI: meshes already in the hand frame).
- :func:`penetration_depth_mm`, :func:`intersection_volume_cm3`, :func:`in_contact` — hand-object
  interaction quality (ObMan-style).

Sampling is seeded (``seed`` int or numpy Generator; the reference code is unseeded). A mesh that is
missing, empty, has NaN/inf vertices, bad face indices or no area raises :class:`MeshFailure`;
:func:`evaluate_pair` turns it into a recorded failure (``failures`` list) — never a silent drop.
Everything is in metres inside; only the reported numbers carry cm/mm units in their names.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hoi_core.geometry.sampling import as_generator, face_areas, sample_surface

#: GF protocol sample count per mesh
N_SAMPLES = 30_000
#: F-score thresholds (mm) per part, GF protocol
HAND_THRESHOLDS_MM = (1.0, 5.0)
OBJECT_THRESHOLDS_MM = (5.0, 10.0)
ALIGNMENTS = ("gf", "hand-frame")


class MeshFailure(ValueError):
    """A mesh cannot be evaluated (missing, empty, NaN, no area). The message says why."""


# ----------------------------------------------------------------------------------------------
# mesh handling
# ----------------------------------------------------------------------------------------------
def mesh_arrays(mesh, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """(vertices float64 (N,3), faces int64 (F,3)) from a (v, f) pair, a trimesh, a MeshResult or a
    result.Mesh; raises :class:`MeshFailure` when the mesh is unusable."""
    if mesh is None:
        raise MeshFailure(f"{name}: missing")
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v, f = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        v, f = mesh.vertices, mesh.faces
        if getattr(mesh, "reason", None):
            raise MeshFailure(f"{name}: {mesh.reason}")
    else:
        raise MeshFailure(f"{name}: not a mesh ({type(mesh).__name__})")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[-1] != 3 or len(v) == 0:
        raise MeshFailure(f"{name}: no vertices (shape {v.shape})")
    if f.ndim != 2 or f.shape[-1] != 3 or len(f) == 0:
        raise MeshFailure(f"{name}: no faces (shape {f.shape})")
    if not np.all(np.isfinite(v)):
        raise MeshFailure(f"{name}: vertices contain NaN or inf")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshFailure(f"{name}: face index out of range")
    area = face_areas(v, f).sum()
    if not (np.isfinite(area) and area > 0):
        raise MeshFailure(f"{name}: zero surface area")
    return v, f


def transform_mesh(mesh, T) -> tuple[np.ndarray, np.ndarray]:
    v, f = mesh_arrays(mesh)
    T = np.asarray(T, dtype=np.float64)
    return v @ T[:3, :3].T + T[:3, 3], f


def sample_points(mesh, n: int = N_SAMPLES, seed=0, name: str = "mesh") -> np.ndarray:
    """``n`` seeded area-weighted surface samples (metres)."""
    v, f = mesh_arrays(mesh, name)
    return sample_surface(v, f, n, seed=seed)


def nn_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each point of ``a`` the distance to its nearest neighbour in ``b``."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(b).query(a, k=1)
    return d


# ----------------------------------------------------------------------------------------------
# chamfer and F-score
# ----------------------------------------------------------------------------------------------
def _points(x, n, rng, name):
    """Point cloud (M,3) passed through; a mesh is sampled."""
    if isinstance(x, np.ndarray) and x.ndim == 2 and x.shape[1] == 3 and x.dtype.kind == "f":
        if len(x) == 0 or not np.all(np.isfinite(x)):
            raise MeshFailure(f"{name}: empty or non-finite point cloud")
        return x.astype(np.float64)
    return sample_points(x, n, rng, name)


def directional_distances(pred, gt, n: int = N_SAMPLES, seed=0) -> tuple[np.ndarray, np.ndarray]:
    """(d_gt_to_pred, d_pred_to_gt) in metres on ``n`` samples of each (GT sampled first)."""
    rng = as_generator(seed)
    g = _points(gt, n, rng, "gt")
    p = _points(pred, n, rng, "pred")
    return nn_distances(g, p), nn_distances(p, g)


def chamfer_from_distances(d_gt_pred: np.ndarray, d_pred_gt: np.ndarray) -> float:
    """cm² from metre distances: mean((100·d1)²) + mean((100·d2)²)."""
    return float(np.mean((100.0 * d_gt_pred) ** 2) + np.mean((100.0 * d_pred_gt) ** 2))


def fscore_from_distances(d_gt_pred, d_pred_gt, thresholds_mm=(1.0, 5.0, 10.0)) -> dict:
    out = {}
    for t in thresholds_mm:
        tau = float(t) / 1000.0
        p1 = float(np.mean(d_gt_pred < tau))
        p2 = float(np.mean(d_pred_gt < tau))
        out[mm_key(t)] = 2.0 * p1 * p2 / (p1 + p2 + 1e-7)
    return out


def mm_key(t) -> str:
    """1.0 → "1mm", 2.5 → "2.5mm"."""
    t = float(t)
    return f"{int(t)}mm" if t == int(t) else f"{t:g}mm"


def chamfer_cm2(pred, gt, n: int = N_SAMPLES, seed=0) -> float:
    """GF-protocol Chamfer distance in cm² (sum of the two mean squared NN distances)."""
    return chamfer_from_distances(*directional_distances(pred, gt, n, seed))


def fscore(pred, gt, thresholds_mm=(1.0, 5.0), n: int = N_SAMPLES, seed=0) -> dict:
    """F-score per threshold (mm): {"1mm": F, "5mm": F}."""
    return fscore_from_distances(*directional_distances(pred, gt, n, seed), thresholds_mm)


# ----------------------------------------------------------------------------------------------
# alignment
# ----------------------------------------------------------------------------------------------
@dataclass
class Alignment:
    """x ↦ scale·x + translation applied to the prediction (``matrix`` is the 4×4)."""

    mode: str
    scale: float = 1.0
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    iterations: int = 0
    rms_m: float | None = None

    @property
    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] *= self.scale
        m[:3, 3] = self.translation
        return m

    def apply(self, points) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) + self.translation

    def to_dict(self) -> dict:
        return {"mode": self.mode, "scale": float(self.scale),
                "translation_m": [float(x) for x in self.translation],
                "iterations": int(self.iterations),
                "rms_m": None if self.rms_m is None else float(self.rms_m)}


def icp_scale_translation(src: np.ndarray, dst: np.ndarray, max_iter: int = 100,
                          tol: float = 1e-5, rms_stop: float = 1e-3) -> Alignment:
    """Find s, t minimising the symmetric closest-point error of ``s·src + t`` against ``dst``.

    Initialised by matching centroids and RMS radii (s0 = rms(dst)/rms(src)); each iteration finds
    closest points in both directions (src→dst and dst→src) and solves the linear least squares
    for [s, tx, ty, tz] over all pairs. Stops after ``max_iter`` iterations, when the RMS error
    improves by less than ``tol`` (metres), or when it is below ``rms_stop`` (metres).
    """
    from scipy.spatial import cKDTree

    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    cs, cd = src.mean(0), dst.mean(0)
    rs = np.sqrt(np.mean(np.sum((src - cs) ** 2, axis=1)))
    rd = np.sqrt(np.mean(np.sum((dst - cd) ** 2, axis=1)))
    s = rd / rs if rs > 0 else 1.0
    t = cd - s * cs
    dtree = cKDTree(dst)
    stree = cKDTree(src)   # s·src + t is a similarity of src: its nearest neighbours are src's
    prev = np.inf
    rms = np.inf
    it = 0
    for it in range(1, max_iter + 1):
        cur = s * src + t
        d1, i1 = dtree.query(cur, k=1)            # src → dst
        d2, i2 = stree.query((dst - t) / s, k=1)  # dst → src, in src's coordinates
        d2 = s * d2                               # s > 0 (kept so below)
        rms = float(np.sqrt((np.sum(d1 ** 2) + np.sum(d2 ** 2)) / (len(d1) + len(d2))))
        if rms < rms_stop or prev - rms < tol:
            break
        prev = rms
        # pairs (x from src, y from dst): minimise sum |s x + t - y|^2
        X = np.concatenate([src, src[i2]])
        Y = np.concatenate([dst[i1], dst])
        xm, ym = X.mean(0), Y.mean(0)
        Xc, Yc = X - xm, Y - ym
        den = np.sum(Xc * Xc)
        s_new = float(np.sum(Xc * Yc) / den) if den > 0 else s
        s = s_new if s_new > 1e-6 else s   # a similarity needs s > 0
        t = ym - s * xm
    return Alignment("gf", float(s), np.asarray(t, dtype=np.float64), it, rms)


def align_gf(pred_hand, gt_hand, n: int = N_SAMPLES, seed=0) -> Alignment:
    """GF protocol: scale+translation ICP of the predicted hand onto the GT hand (apply to both)."""
    rng = as_generator(seed)
    g = sample_points(gt_hand, n, rng, "gt hand")
    p = sample_points(pred_hand, n, rng, "pred hand")
    return icp_scale_translation(p, g)


def align_hand_frame(*_args, **_kw) -> Alignment:
    """iHOI protocol: no alignment (both meshes already in the hand frame)."""
    return Alignment("hand-frame")


# ----------------------------------------------------------------------------------------------
# interaction metrics
# ----------------------------------------------------------------------------------------------
def _closest_distance(points, v, f) -> np.ndarray:
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64),
                                               np.ascontiguousarray(v), np.ascontiguousarray(f))
    return np.sqrt(np.maximum(d2, 0))


def penetration_depth_mm(hand, obj, sign: str = "auto") -> float:
    """Largest distance (mm) from a hand vertex inside the object to the object surface (0 if none)."""
    from hoi_core.geometry.sdf import inside_mask

    hv, _ = mesh_arrays(hand, "hand")
    ov, of = mesh_arrays(obj, "object")
    ins = inside_mask(ov, of, hv, method=sign)
    if not np.any(ins):
        return 0.0
    return float(1000.0 * _closest_distance(hv[ins], ov, of).max())


def intersection_volume_cm3(hand, obj, pitch: float = 0.001, sign: str = "auto") -> float:
    """Volume (cm³) inside both meshes, by voxel counting at ``pitch`` metres (cell centres)."""
    from hoi_core.geometry.sdf import inside_mask

    hv, hf = mesh_arrays(hand, "hand")
    ov, of = mesh_arrays(obj, "object")
    lo = np.maximum(hv.min(0), ov.min(0))
    hi = np.minimum(hv.max(0), ov.max(0))
    if np.any(hi <= lo):
        return 0.0
    axes = [np.arange(lo[i] + pitch / 2, hi[i], pitch) for i in range(3)]
    if any(len(a) == 0 for a in axes):
        return 0.0
    P = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    in_o = inside_mask(ov, of, P, method=sign)
    if not np.any(in_o):
        return 0.0
    in_h = inside_mask(hv, hf, P[in_o], method=sign)
    return float(in_h.sum() * pitch ** 3 * 1e6)


def in_contact(hand, obj, threshold_mm: float = 5.0, sign: str = "auto") -> bool:
    """True if the hand touches the object: some hand vertex is within ``threshold_mm`` of the
    object surface or inside it. The dataset ``contact_ratio`` is the mean of this."""
    from hoi_core.geometry.sdf import inside_mask

    hv, _ = mesh_arrays(hand, "hand")
    ov, of = mesh_arrays(obj, "object")
    if _closest_distance(hv, ov, of).min() <= threshold_mm / 1000.0:
        return True
    return bool(np.any(inside_mask(ov, of, hv, method=sign)))


def interaction_metrics(hand, obj, contact_mm: float = 5.0, pitch: float = 0.001) -> dict:
    return {"penetration_depth_mm": penetration_depth_mm(hand, obj),
            "intersection_volume_cm3": intersection_volume_cm3(hand, obj, pitch=pitch),
            "in_contact": in_contact(hand, obj, contact_mm)}


# ----------------------------------------------------------------------------------------------
# one pair, and a summary over many
# ----------------------------------------------------------------------------------------------
def evaluate_pair(pred_hand=None, gt_hand=None, pred_object=None, gt_object=None, *,
                  parts=("hand", "object"), align: str = "gf", n: int = N_SAMPLES, seed=0,
                  hand_thresholds_mm=HAND_THRESHOLDS_MM, object_thresholds_mm=OBJECT_THRESHOLDS_MM,
                  interaction: bool = False) -> dict:
    """Metrics of one sample. Returns a dict::

        {"alignment": {...} | None, "n_samples": n, "seed": seed,
         "hand": {"chamfer_cm2": .., "fscore": {"1mm": .., "5mm": ..}} | None,
         "object": {...} | None, "interaction": {...} (if asked),
         "failures": [{"part": .., "reason": ..}]}

    A part that cannot be evaluated (missing/empty/NaN mesh, or GF alignment impossible) is None
    and listed in ``failures``.
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got {align!r}")
    rng = as_generator(seed)
    out = {"alignment": None, "n_samples": int(n), "seed": seed if isinstance(seed, int) else None,
           "failures": []}
    for part in ("hand", "object"):
        out[part] = None
    alignment = None
    if align == "gf":
        try:
            alignment = align_gf(pred_hand, gt_hand, n, rng)
        except MeshFailure as e:
            for part in parts:
                out["failures"].append({"part": part, "reason": f"gf alignment impossible: {e}"})
            return out
    else:
        alignment = align_hand_frame()
    out["alignment"] = alignment.to_dict()
    T = alignment.matrix
    aligned = {}
    for part, pred, gt, ths in (("hand", pred_hand, gt_hand, hand_thresholds_mm),
                                ("object", pred_object, gt_object, object_thresholds_mm)):
        if part not in parts:
            continue
        try:
            pv, pf = transform_mesh(mesh_arrays(pred, f"pred {part}"), T)
            gv, gf = mesh_arrays(gt, f"gt {part}")
            d1, d2 = directional_distances((pv, pf), (gv, gf), n, rng)
            out[part] = {"chamfer_cm2": chamfer_from_distances(d1, d2),
                         "fscore": fscore_from_distances(d1, d2, ths)}
            aligned[part] = (pv, pf)
        except MeshFailure as e:
            out["failures"].append({"part": part, "reason": str(e)})
    if interaction:
        try:
            ph = aligned.get("hand") or transform_mesh(pred_hand, T)
            po = aligned.get("object") or transform_mesh(pred_object, T)
            out["interaction"] = interaction_metrics(ph, po)
        except MeshFailure as e:
            out["interaction"] = None
            out["failures"].append({"part": "interaction", "reason": str(e)})
    return out


def summarize(records: list[dict], parts=("hand", "object")) -> dict:
    """Dataset summary: mean and median over evaluated samples **and** the failure count.

    ``records`` are :func:`evaluate_pair` outputs, each with an ``"id"``. A failed part is not
    averaged in (as in the reference code) but counted in ``failures`` with its id and reason, so
    the mean is always reported next to how many samples it covers.
    """
    summ = {"n": len(records), "failures": [], "parts": {}}
    for r in records:
        for fl in r.get("failures", []):
            summ["failures"].append({"id": r.get("id"), **fl})
    for part in parts:
        vals = [r[part] for r in records if r.get(part)]
        entry = {"evaluated": len(vals), "failed": len(records) - len(vals)}
        if vals:
            cd = np.array([v["chamfer_cm2"] for v in vals])
            entry["chamfer_cm2"] = float(cd.mean())
            entry["chamfer_cm2_median"] = float(np.median(cd))
            keys = list(vals[0]["fscore"].keys())
            entry["fscore"] = {k: float(np.mean([v["fscore"][k] for v in vals])) for k in keys}
        else:
            entry["chamfer_cm2"] = None
            entry["fscore"] = {}
        summ["parts"][part] = entry
    inter = [r["interaction"] for r in records if r.get("interaction")]
    if inter:
        summ["interaction"] = {
            "evaluated": len(inter),
            "penetration_depth_mm": float(np.mean([x["penetration_depth_mm"] for x in inter])),
            "intersection_volume_cm3": float(np.mean([x["intersection_volume_cm3"] for x in inter])),
            "contact_ratio": float(np.mean([x["in_contact"] for x in inter])),
        }
    return summ
