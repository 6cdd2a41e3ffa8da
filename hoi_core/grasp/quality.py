"""Grasp quality figures: penetration, intersection volume, contact, distance, simulation.

All inputs are in the object frame ``o`` (metres); the figures carry their units in their names.

- ``max_penetration_mm`` / ``mean_penetration_mm``: depth of the hand vertices inside the object
  (exact signed distance to the object mesh; G-HOP's maxD / avgD; mean over the inside vertices).
- ``intersection_volume_cm3``: volume inside both meshes, voxelised at 1 mm on the region around
  the penetrating hand vertices (iHOI / G-HOP "vol").
- ``contact_regions``: hand regions (palm, thumb, index, middle, ring, pinky; a vertex belongs to
  the part with its largest skinning weight) with a vertex within 2 mm of the object surface (or
  inside it); ``n_contact_regions`` counts them, ``contact_fingertips`` counts the distal
  phalanges in contact.
- ``min_distance_mm``: smallest hand-object distance (0 when touching or penetrating).
- ``sim_displacement_cm``: the object dropped under gravity with the hand fixed (pybullet): see
  :func:`simulation_displacement`.
"""
from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np

from hoi_core.grasp.sdf_grid import exact_sdf
from hoi_core.hand import skeleton

CONTACT_THRESHOLD = 0.002  # metres
REGIONS = ("palm", "thumb", "index", "middle", "ring", "pinky")

#: The quality goals: a grasp passes (:func:`passes`) when all of these hold: penetration depth,
#: contact regions, distance to the surface and, when simulated, the object's displacement.
GOALS = {"max_penetration_mm": 2.0, "n_contact_regions": 3, "min_distance_mm": 5.0,
         "sim_displacement_cm": 2.0}


def part_labels(weights: np.ndarray) -> np.ndarray:
    """(V,) joint index (MANO order, 0 = wrist/palm) with the largest skinning weight."""
    return np.argmax(np.asarray(weights), axis=1)


def region_of_part() -> np.ndarray:
    """(16,) index into :data:`REGIONS` for each of the 16 joints."""
    out = np.zeros(16, dtype=np.int64)
    for name, idx in skeleton.FINGERS.items():
        out[list(idx)] = REGIONS.index(name)
    return out


def intersection_volume(hand_v, hand_f, obj_v, obj_f, s_hand=None, pitch: float = 0.001,
                        sdf=None) -> float:
    """Volume (m³) inside both closed meshes, counted on a ``pitch`` voxel grid.

    Only voxels within 1.2 cm of a hand vertex that is within 2 mm of the object (or inside it)
    can be in both meshes as long as no hand part is more than 1.2 cm thick beyond its contacts,
    so the grid is restricted to them; each is then classified exactly (winding number) against
    both meshes.

    sdf: an optional :class:`~hoi_core.grasp.sdf_grid.ObjectSDF` of the object: voxels whose grid
    value is farther from zero than the grid's interpolation error bound (0.75 pitch + 0.1 mm,
    checked in tests/grasp) are classified by it, only the others exactly (same result, faster).
    """
    from scipy.spatial import cKDTree

    if s_hand is None:
        s_hand = exact_sdf(hand_v, obj_v, obj_f)
    near = s_hand < CONTACT_THRESHOLD
    if not near.any():
        return 0.0
    pts = hand_v[near]
    lo = np.maximum(pts.min(0) - 0.012, obj_v.min(0))
    hi = np.minimum(pts.max(0) + 0.012, obj_v.max(0))
    if np.any(hi <= lo):
        return 0.0
    ax = [np.arange(lo[i] + pitch / 2, hi[i], pitch) for i in range(3)]
    if np.prod([len(a) for a in ax]) > 8_000_000:
        return intersection_volume(hand_v, hand_f, obj_v, obj_f, s_hand, pitch * 2, sdf)
    q = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    d, _ = cKDTree(pts).query(q, distance_upper_bound=0.012)
    q = q[np.isfinite(d)]
    if len(q) == 0:
        return 0.0
    if sdf is not None:
        import torch

        with torch.no_grad():
            g = sdf(torch.from_numpy(q)).double().numpy()
        bound = 0.75 * sdf.pitch + 1e-4
        in_obj = g < -bound
        band = np.abs(g) <= bound
        if band.any():
            in_obj[band] = exact_sdf(q[band], obj_v, obj_f) < 0
    else:
        in_obj = exact_sdf(q, obj_v, obj_f) < 0
    if not in_obj.any():
        return 0.0
    in_hand = exact_sdf(q[in_obj], hand_v, hand_f) < 0
    return float(in_hand.sum()) * pitch ** 3


def static_quality(hand_v: np.ndarray, hand_f: np.ndarray, labels: np.ndarray, obj_v: np.ndarray,
                   obj_f: np.ndarray, volume: bool = True) -> dict:
    """Penetration, intersection volume, contacts and distance of one posed hand (object frame)."""
    s = exact_sdf(hand_v, obj_v, obj_f)
    depth = np.maximum(-s, 0.0)
    inside = s < 0
    near = s <= CONTACT_THRESHOLD
    reg = region_of_part()[labels]
    regions = [REGIONS[r] for r in range(len(REGIONS)) if np.any(near & (reg == r))]
    distal = [idx[2] for idx in skeleton.FINGERS.values()]
    tips = sum(bool(np.any(near & (labels == j))) for j in distal)
    q = {
        "max_penetration_mm": float(depth.max() * 1000.0),
        "mean_penetration_mm": float(depth[inside].mean() * 1000.0) if inside.any() else 0.0,
        "n_inside_vertices": int(inside.sum()),
        "min_distance_mm": float(max(s.min(), 0.0) * 1000.0),
        "contact_regions": regions,
        "n_contact_regions": len(regions),
        "contact_fingertips": int(tips),
    }
    if volume:
        q["intersection_volume_cm3"] = intersection_volume(hand_v, hand_f, obj_v, obj_f, s) * 1e6
    return q


def passes(q: dict, with_sim: bool = True, goals: dict | None = None) -> bool:
    """Whether quality ``q`` meets ``goals`` (default :data:`GOALS`; a dict with the same keys,
    ``sim_displacement_cm`` needed only when ``with_sim`` and ``q`` has a simulation figure):
    penetration and distance at most, contact regions at least, simulation displacement at most."""
    goals = GOALS if goals is None else goals
    ok = (q["max_penetration_mm"] <= goals["max_penetration_mm"]
          and q["n_contact_regions"] >= goals["n_contact_regions"]
          and q["min_distance_mm"] <= goals["min_distance_mm"])
    if with_sim and "sim_displacement_cm" in q:
        ok = ok and q["sim_displacement_cm"] <= goals["sim_displacement_cm"]
    return bool(ok)


# ----------------------------------------------------------------------------------------------
# simulation displacement (pybullet)
# ----------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (pybullet and V-HACD print progress there)."""
    try:
        fd = os.dup(1)
    except OSError:  # no real stdout
        yield
        return
    try:
        with open(os.devnull, "w") as dn:
            os.dup2(dn.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


class SimObject:
    """Collision geometry of an object for pybullet, built once and reused for many grasps.

    The object is its convex hull when that is close to the object (hull volume <= 1.1 x the
    volume: bottles, cans, boxes, phones...), else a V-HACD convex decomposition (pybullet's
    built-in ``vhacd``; bowls, mugs, drills...). ``pieces`` is a list of (vertices) convex hulls.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, density: float = 500.0,
                 vhacd_resolution: int = 40000):
        import trimesh

        m = trimesh.Trimesh(vertices, faces, process=False)
        self.volume = float(m.volume)
        self.mass = max(density * self.volume, 0.005)
        self.com = np.asarray(m.center_mass)
        hull = m.convex_hull
        self.method = "convex_hull"
        self.pieces = [np.asarray(hull.vertices)]
        if hull.volume > 1.1 * self.volume:
            pieces = self._vhacd(m, vhacd_resolution)
            if pieces:
                self.pieces, self.method = pieces, "vhacd"

    @classmethod
    def from_pieces(cls, pieces, com, mass: float, volume: float, method: str) -> "SimObject":
        """A SimObject from stored convex pieces (the grasp library keeps them on disk: V-HACD of
        a concave object takes seconds to tens of seconds)."""
        self = cls.__new__(cls)
        self.pieces = [np.asarray(p, np.float64) for p in pieces]
        self.com = np.asarray(com, np.float64)
        self.mass, self.volume, self.method = float(mass), float(volume), str(method)
        return self

    @staticmethod
    def _vhacd(m, resolution):
        import pybullet as p
        import trimesh

        with tempfile.TemporaryDirectory() as d:
            src, dst, log = (os.path.join(d, n) for n in ("in.obj", "out.obj", "log.txt"))
            m.export(src)
            cid = p.connect(p.DIRECT)
            try:
                with _quiet_stdout():
                    p.vhacd(src, dst, log, resolution=resolution, maxNumVerticesPerCH=48,
                            concavity=0.0015, physicsClientId=cid)
            finally:
                p.disconnect(cid)
            if not os.path.exists(dst):
                return []
            pieces, cur = [], []
            with open(dst) as fh:
                lines = fh.readlines()
            for line in lines:
                if line.startswith("o "):
                    if cur:
                        pieces.append(np.array(cur))
                    cur = []
                elif line.startswith("v "):
                    cur.append([float(x) for x in line.split()[1:4]])
            if cur:
                pieces.append(np.array(cur))
        out = []
        for pc in pieces:
            # a piece with fewer than 4 points or no volume (flat) carries no collision volume
            if len(pc) >= 4 and np.linalg.matrix_rank(pc - pc.mean(0), tol=1e-7) == 3:
                h = trimesh.convex.convex_hull(pc)
                if h.volume > 1e-9:
                    out.append(np.asarray(h.vertices))
        return out


def hand_clusters(labels: np.ndarray, rest_vertices: np.ndarray, faces: np.ndarray,
                  tol: float = 0.0015, max_depth: int = 4, seed: int = 0) -> np.ndarray:
    """(V,) piece index of each hand vertex for :func:`hand_pieces`.

    Starts from the parts (the joint with the largest skinning weight: rigid between joints) and
    splits a part in two (k-means on position and normal, rest pose) while the convex hull of its
    vertices reaches more than ``tol`` outside the closed hand surface (the palm hollow, the thenar
    fold), so that the convex pieces hug the real surface. ``rest_vertices``: (V,3), or (P,V,3)
    posed copies (rest first) that are all checked.
    """
    import trimesh
    from scipy.cluster.vq import kmeans2

    labels = np.asarray(labels)
    poses = np.asarray(rest_vertices, np.float64)
    poses = poses[None] if poses.ndim == 2 else poses  # (P,V,3): the rest pose first
    rv = poses[0]
    rf = np.asarray(faces, np.int64)
    m = trimesh.Trimesh(rv, rf, process=False)
    nrm = np.asarray(m.vertex_normals)
    feat = np.concatenate([rv, 0.02 * nrm], 1)
    rng = np.random.default_rng(seed)

    def bulge(idx):
        worst = 0.0
        for pv in poses:
            pc = pv[idx]
            if len(pc) < 8 or np.linalg.matrix_rank(pc - pc.mean(0), tol=1e-7) < 3:
                continue
            h = trimesh.convex.convex_hull(pc)
            q, _ = trimesh.sample.sample_surface(h, 600, seed=int(rng.integers(2**31)))
            worst = max(worst, float(exact_sdf(q, pv, rf).max()))
            if worst > tol:
                break
        return worst

    out = np.zeros(len(labels), np.int64)
    pieces = []
    stack = [(np.nonzero(labels == j)[0], 0) for j in np.unique(labels)]
    while stack:
        idx, depth = stack.pop()
        if depth < max_depth and len(idx) >= 32 and bulge(idx) > tol:
            _c, lab = kmeans2(feat[idx], 2, seed=np.random.default_rng(int(idx[0]) + depth), minit="++")
            if 0 < lab.sum() < len(lab):
                stack += [(idx[lab == 0], depth + 1), (idx[lab == 1], depth + 1)]
                continue
        pieces.append(idx)
    for k, idx in enumerate(pieces):
        out[idx] = k
    return out


def hand_pieces(hand_v: np.ndarray, pieces: np.ndarray, min_points: int = 8) -> list:
    """Convex pieces of a posed hand: the vertex sets of ``pieces`` (:func:`hand_clusters`; each
    lies within one rigid part, so its hull follows the part) for convex collision shapes. The
    built-in hand's parts are round cones and a rounded box, i.e. nearly convex; Hasson et al.'s
    simulation uses a convex decomposition of the hand as well."""
    hv = np.asarray(hand_v, np.float64)
    out = []
    for j in np.unique(pieces):
        pc = hv[pieces == j]
        if len(pc) >= min_points and np.linalg.matrix_rank(pc - pc.mean(0), tol=1e-7) == 3:
            out.append(pc)
    return out


def simulation_displacement(sim_obj: SimObject, hand_v: np.ndarray, hand_f: np.ndarray,
                            seconds: float = 1.0, gravity=(0.0, 0.0, -9.81), hz: int = 240,
                            friction: float = 0.8, pieces: np.ndarray | None = None,
                            early_exit: bool = True) -> float:
    """Displacement (metres) of the object's centre of mass after ``seconds`` of simulation.

    The hand is static: with ``pieces`` (:func:`hand_clusters`, what grasp synthesis uses) a set
    of convex pieces, the hulls of the posed vertices of each piece; without, one concave triangle
    mesh (``GEOM_FORCE_CONCAVE_TRIMESH``: a thin shell, through which pybullet lets convex objects
    tunnel — we measured grasps "dropping" 4.5 m with the shell that stay within 1 cm with the
    pieces). The object is a dynamic body made of the convex pieces of ``sim_obj`` with mass
    density 500 kg/m³, starting at rest in the grasp. Gravity is along -z of the object frame
    (the object is lifted upright as it stood on the table). Friction coefficient ``friction``
    (hand and object), 240 Hz steps. This is the protocol of Hasson et al. / GraspTTA / G-HOP up
    to their unstated choices (duration, friction, gravity axis).

    early_exit: checked every 12 steps — an object entirely below the hand along gravity is in
    free fall, the run stops and its end position is extrapolated (pybullet's small default
    damping is ignored there); this only shortens runs whose outcome (dropped) is decided.
    """
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(*gravity, physicsClientId=cid)
        p.setTimeStep(1.0 / hz, physicsClientId=cid)
        if pieces is None:
            hand_shape = p.createCollisionShape(
                p.GEOM_MESH, vertices=np.asarray(hand_v, np.float64).tolist(),
                indices=np.asarray(hand_f, np.int32).reshape(-1).tolist(),
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
            hands = [p.createMultiBody(0.0, hand_shape, physicsClientId=cid)]
        else:
            hands = [p.createMultiBody(0.0, p.createCollisionShape(p.GEOM_MESH, vertices=pc.tolist(),
                                                                   physicsClientId=cid), physicsClientId=cid)
                     for pc in hand_pieces(hand_v, pieces)]
        com = sim_obj.com
        shapes = [p.createCollisionShape(p.GEOM_MESH, vertices=(pc - com).tolist(), physicsClientId=cid)
                  for pc in sim_obj.pieces]
        if len(shapes) == 1:
            body = p.createMultiBody(sim_obj.mass, shapes[0], basePosition=com.tolist(), physicsClientId=cid)
        else:
            n = len(shapes)
            body = p.createMultiBody(
                sim_obj.mass * 1e-3, -1, basePosition=com.tolist(),
                linkMasses=[sim_obj.mass / n] * n, linkCollisionShapeIndices=shapes,
                linkVisualShapeIndices=[-1] * n, linkPositions=[[0, 0, 0]] * n,
                linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
                linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
                linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
                physicsClientId=cid)
            for li in range(-1, n):
                for lj in range(li + 1, n):
                    p.setCollisionFilterPair(body, body, li, lj, 0, physicsClientId=cid)
        for b in hands + [body]:
            for li in range(-1, p.getNumJoints(b, physicsClientId=cid)):
                p.changeDynamics(b, li, lateralFriction=friction, spinningFriction=0.001,
                                 rollingFriction=0.0001, restitution=0.0, physicsClientId=cid)
        start = np.array(p.getBasePositionAndOrientation(body, physicsClientId=cid)[0])
        g = np.asarray(gravity, np.float64)
        gn = g / (np.linalg.norm(g) + 1e-12)
        hand_low = float((np.asarray(hand_v, np.float64) @ gn).max())  # the hand's lowest point
        radius = max(float(np.linalg.norm(pc - com, axis=1).max()) for pc in sim_obj.pieces)
        steps = int(round(seconds * hz))
        for k in range(1, steps + 1):
            p.stepSimulation(physicsClientId=cid)
            if not early_exit or k % 12:
                continue
            pos = np.array(p.getBasePositionAndOrientation(body, physicsClientId=cid)[0])
            v = np.array(p.getBaseVelocity(body, physicsClientId=cid)[0])
            # entirely below the hand along gravity: nothing can stop it any more (free fall)
            if pos @ gn - radius > hand_low + 1e-3:
                rest_t = (steps - k) / hz
                return float(np.linalg.norm(pos + v * rest_t + 0.5 * g * rest_t ** 2 - start))
        end = np.array(p.getBasePositionAndOrientation(body, physicsClientId=cid)[0])
        return float(np.linalg.norm(end - start))
    finally:
        p.disconnect(cid)
