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

The parts live in :mod:`~hoi_core.grasp.init` (step 2), :mod:`~hoi_core.grasp.proxy` (zones,
reduced model, hand proxy, object points), :mod:`~hoi_core.grasp.objective` (step 3: the named
weights of :class:`~hoi_core.grasp.objective.GraspObjective`) and :mod:`~hoi_core.grasp.select`
(step 4's back-off, ranking and selection); this module runs the search and re-exports them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from hoi_core.grasp import quality as Q
from hoi_core.grasp.init import (INIT_PRESETS, _axis_angle_to_rotmat, _frame, _random_perp,  # noqa: F401
                                 _rotmat_to_axis_angle, initial_candidates, preclose)
from hoi_core.grasp.objective import (DEFAULT_OBJECTIVE, GraspObjective, OptimiseResult, _Adam,  # noqa: F401
                                      _softmin, optimise)
from hoi_core.grasp.proxy import HandProxy, HandZones, hand_zones, object_points, reduced_model  # noqa: F401
from hoi_core.grasp.sdf_grid import ObjectSDF
from hoi_core.grasp.select import back_off, rank_key, select_diverse
from hoi_core.hand import limits as hand_limits
from hoi_core.hand.poses import PRESETS

_back_off = back_off  # the former private names
_rank_key = rank_key


@dataclass
class Grasp:
    """One grasp: hand parameters in the object frame ``o`` (the hand posed on the mesh as given).

    ``quality`` holds the grasp's figures (:mod:`hoi_core.grasp.quality`), ``passes_goals`` and
    the search record (``quality["search"]``); ``timings`` the wall times in seconds
    (``seconds_per_grasp``, ``sdf``, ``optimise``, ``evaluate_and_simulate``), kept apart so that
    the figures of a seeded run are the same every time."""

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
    timings: dict[str, float] = field(default_factory=dict)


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
class Candidate:
    """One optimised and evaluated candidate of a search round (object frame)."""

    global_orient: np.ndarray  # (3,)
    transl: np.ndarray  # (3,)
    hand_pose: np.ndarray  # (45,)
    betas: np.ndarray  # (10,)
    vertices: np.ndarray  # (V,3)
    joints: np.ndarray  # (21,3)
    init: str  # "family:preset"
    quality: dict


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



def synthesize_grasps(object_mesh, n: int = 5, rng=None, hand_model=None, fast: bool = False,
                      side: str = "right", betas=None, n_candidates: int | None = None,
                      iters: int | None = None, simulate: bool = True, verbose: bool = False,
                      threads: int | None = 1, max_rounds: int | None = None,
                      support_frac: float = 0.4, sim_object=None, volume: bool = True, proposals=None,
                      objective: GraspObjective = DEFAULT_OBJECTIVE) -> list:
    """Synthesise ``n`` diverse, ranked grasps of a closed object mesh.

    object_mesh: an :class:`~hoi_core.objects.ObjectMesh`, a trimesh.Trimesh or a (vertices, faces)
    pair, in metres (object frame ``o``). rng: ``numpy.random.Generator`` or int seed.
    hand_model: a :class:`hoi_core.hand.HandModel` (default: the built-in hand of ``side``).
    fast: fewer candidates and iterations (tests, previews). Returns a list of :class:`Grasp`,
    best first; each has its quality figures (see :mod:`hoi_core.grasp.quality`) with the search
    record ``quality["search"]`` (rounds, candidates, Adam steps, simulations, the objective's
    settings), and its wall times in ``timings`` (``seconds_per_grasp`` = the total wall time / n).

    objective: the refinement objective's weights, temperatures and rates
    (:class:`~hoi_core.grasp.objective.GraspObjective`).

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
        return _synthesize(object_mesh, n=n, rng=rng, hand_model=hand_model, fast=fast, side=side, betas=betas,
                           n_candidates=n_candidates, iters=iters, simulate=simulate, verbose=verbose,
                           max_rounds=max_rounds, support_frac=support_frac, sim_object=sim_object,
                           volume=volume, proposals=proposals, objective=objective)
    finally:
        torch.set_num_threads(old)


def _object_arrays(object_mesh):
    from hoi_core.errors import InputError

    if hasattr(object_mesh, "vertices") and hasattr(object_mesh, "faces"):
        ov, of = np.asarray(object_mesh.vertices, np.float64), np.asarray(object_mesh.faces, np.int64)
    else:
        ov, of = (np.asarray(a) for a in object_mesh)
        ov, of = ov.astype(np.float64), of.astype(np.int64)
    if ov.ndim != 2 or ov.shape[1] != 3 or len(of) == 0 or not np.isfinite(ov).all():
        raise InputError("object mesh must have finite (N,3) vertices and at least one face")
    return ov, of


def _synthesize(object_mesh, *, n: int, rng, hand_model, fast: bool, side: str, betas, n_candidates: int | None,
                iters: int | None, simulate: bool, verbose: bool, max_rounds: int | None, support_frac: float,
                sim_object=None, volume: bool = True, proposals=None,
                objective: GraspObjective = DEFAULT_OBJECTIVE) -> list:
    from hoi_core.errors import InputError
    from hoi_core.hand import HandModel

    t0 = time.perf_counter()
    rng = np.random.default_rng(rng)
    ov, of = _object_arrays(object_mesh)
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
    obj_pts = object_points(ov, of, 1500, seed=int(rng.integers(2**31)))
    sim_obj = (sim_object if sim_object is not None else Q.SimObject(ov, of)) if simulate else None
    cands: list[Candidate] = []
    t_opt = 0.0
    n_iters = []
    n_rounds = 0

    def simulate_one(c: Candidate) -> None:
        c.quality["sim_displacement_cm"] = Q.simulation_displacement(sim_obj, c.vertices, hand_f, pieces=pieces) * 100.0

    def n_holding() -> int:
        return sum(Q.passes(c.quality) and "sim_displacement_cm" in c.quality for c in cands)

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
        res = optimise(sdf, sub_model, sub_zones, go, tr, hp, be, iters=iters, side=side,
                       proxy=proxy, obj_points=obj_pts, support=sup_w, objective=objective)
        go, tr, hp = res.global_orient, res.transl, res.hand_pose
        n_iters.append(res.iters)
        t_opt += time.perf_counter() - ta
        with torch.no_grad():
            out = model(global_orient=torch.tensor(go, dtype=torch.float32),
                        hand_pose=torch.tensor(hp, dtype=torch.float32),
                        betas=torch.tensor(be, dtype=torch.float32), transl=torch.tensor(tr, dtype=torch.float32))
        hv = out.vertices.numpy().astype(np.float64)
        hj = out.joints.numpy().astype(np.float64)
        for b in range(B):
            q = Q.static_quality(hv[b], hand_f, zones.labels, ov, of, volume=False)
            shift, q = back_off(hv[b], hand_f, zones.labels, ov, of, sdf, q)
            cands.append(Candidate(global_orient=go[b], transl=tr[b] + shift, hand_pose=hp[b], betas=be[b],
                                   vertices=hv[b] + shift, joints=hj[b] + shift, init=f"{fam[b]}:{nm[b]}",
                                   quality=q))
        if not simulate:
            break
        # simulate the statically valid candidates, best first, until n of them hold the object
        order = sorted(range(len(cands)), key=lambda b: rank_key(cands[b].quality), reverse=True)
        for b in order:
            if n_holding() >= n:
                break
            if Q.passes(cands[b].quality, with_sim=False) and "sim_displacement_cm" not in cands[b].quality:
                simulate_one(cands[b])
        if n_holding():
            break
    order = sorted(range(len(cands)), key=lambda b: rank_key(cands[b].quality), reverse=True)
    chosen = select_diverse(order, [c.joints[0] for c in cands],
                            [_axis_angle_to_rotmat(c.global_orient) for c in cands], n)
    for b in chosen:
        c = cands[b]
        if simulate and "sim_displacement_cm" not in c.quality:
            simulate_one(c)
        if volume:
            c.quality["intersection_volume_cm3"] = Q.intersection_volume(c.vertices, hand_f, ov, of, sdf=sdf) * 1e6
    if simulate:  # the selection may have changed the order of the simulated ones
        chosen.sort(key=lambda b: rank_key(cands[b].quality), reverse=True)
    total = time.perf_counter() - t0
    search = {"rounds": n_rounds, "candidates": len(cands), "iters": n_iters,
              "simulated": sum("sim_displacement_cm" in c.quality for c in cands), "objective": objective.to_dict()}
    grasps = []
    for rank, b in enumerate(chosen):
        c = cands[b]
        q = c.quality
        q["passes_goals"] = Q.passes(q, with_sim=simulate)
        q["search"] = dict(search)
        timings = {"seconds_per_grasp": total / n, "sdf": t_sdf, "optimise": t_opt,
                   "evaluate_and_simulate": total - t_sdf - t_opt}
        grasps.append(Grasp(global_orient=c.global_orient, hand_pose=c.hand_pose, betas=c.betas, transl=c.transl,
                            quality=q, vertices=c.vertices.astype(np.float32), joints=c.joints,
                            oTh=_oTh(model, c.global_orient, c.betas, c.transl), side=side, rank=rank, init=c.init,
                            hand_model=getattr(model, "name", "builtin"), timings=timings))
    if verbose:
        print(f"sdf {t_sdf:.2f}s grid {sdf.shape}, optimise {t_opt:.2f}s ({n_rounds} x {B} x {n_iters}), total {total:.2f}s; "
              f"sim {getattr(sim_obj, 'method', '-')}")
    return grasps
