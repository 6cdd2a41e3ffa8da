"""The hand of a composed frame: the hand model (built-in or the user's MANO), the grasp chosen
for the object (synthesised, or drawn from the object's grasp library; gated by the quality goals
or :data:`RELAXED_GRASP_GATE`), the hand posed by those parameters, and parameters re-expressed
in another frame (:func:`params_to_world`)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hoi_core.scene.rig import _matrix_to_rotvec, _rotvec_to_matrix

if TYPE_CHECKING:
    from hoi_core.scene.compose import SceneSettings


_HAND_CACHE: dict = {}


def _hand_model(side: str, mano: str | None = None):
    """The built-in hand, or MANO's from the user's file(s) ``mano`` (cached per side and file)."""
    from hoi_core.hand import HandModel

    key = (side, mano)
    if key not in _HAND_CACHE:
        if mano is None:
            m = HandModel.builtin(side=side)
        else:
            from hoi_core.hand.mano import ManoFiles

            m = HandModel(ManoFiles(mano, what="[hand].mano").arrays(side), name="mano")
        m.eval()
        _HAND_CACHE[key] = m
    return _HAND_CACHE[key]


#: The least a grasp must achieve to be used when ``require_goals`` is off: touching the object
#: (min distance <= 5 mm) with at least 2 contact regions and at most 5 mm penetration.
RELAXED_GRASP_GATE = {"max_penetration_mm": 5.0, "n_contact_regions": 2, "min_distance_mm": 5.0}


def grasp_acceptable(q: dict, require_goals: bool) -> bool:
    """Whether a grasp with quality ``q`` may be used in a scene."""
    if require_goals:
        return bool(q.get("passes_goals", False))
    from hoi_core.grasp import quality as Q

    try:
        return Q.passes(q, with_sim=False, goals=RELAXED_GRASP_GATE)
    except KeyError:
        return False


_LIBRARY = None


def default_library():
    """The process's in-memory grasp library (used when compose_scene gets none)."""
    global _LIBRARY
    if _LIBRARY is None:
        from hoi_core.grasp.library import GraspLibrary

        _LIBRARY = GraspLibrary(None)
    return _LIBRARY


def _library_grasp(obj, side: str, rng: np.random.Generator, settings: "SceneSettings", library):
    """A grasp of ``obj`` from its library entry (synthesised once per object, see
    :mod:`hoi_core.grasp.library`): one of the entry's grasps passing the quality goals, drawn by
    ``rng`` (else, unless ``require_goals``, one passing :data:`RELAXED_GRASP_GATE`), perturbed
    and re-checked (:func:`hoi_core.grasp.library.perturb`). A dict of hand parameters (object
    frame), ``quality``, ``rank`` and ``library`` (what was used), or ``None`` when none is usable —
    with the quality of the best rejected grasp (``{}`` when one was used): ``(grasp, rejected)``."""
    from hoi_core.grasp.library import LibrarySettings, perturb

    model = _hand_model(side, settings.mano)
    entry = library.get(obj, model, LibrarySettings(settings.grasp_library_size, settings.grasp_fast))
    qs = entry.qualities
    usable, tier = [k for k, q in enumerate(qs) if q.get("passes_goals")], "goals"
    if not usable and not settings.grasp_require_goals:
        usable, tier = [k for k, q in enumerate(qs) if grasp_acceptable(q, False)], "relaxed"
    if not usable:
        return None, (dict(qs[0]) if qs else {})
    k = usable[int(rng.integers(len(usable)))]
    if tier == "goals":
        accept = lambda q: bool(q.get("passes_goals"))  # noqa: E731
    else:
        accept = lambda q: grasp_acceptable(q, False)  # noqa: E731
    params, q, info = perturb(entry, k, obj, model, library.hand(model), rng, settings.grasp_jitter, accept)
    return {**params, "quality": q, "rank": int(k),
            "library": {"key": entry.key[:16], "grasp": int(k), "grasps": len(entry), "usable": len(usable),
                        "gate": tier, "jitter": float(info["jitter"]), "jitter_tries": int(info["tries"])}}, {}


def _grasp(obj, side: str, rng: np.random.Generator, settings: "SceneSettings", library=None):
    """The best usable grasp of ``obj`` (hand parameters in the object frame): the first ranked
    grasp that passes the quality goals, else (unless ``require_goals``) the first one that passes
    :data:`RELAXED_GRASP_GATE`; ``None`` when there is none. With ``settings.grasp_library``, a
    grasp of the object's library instead (:func:`_library_grasp`). Returns ``(grasp, rejected)``:
    ``rejected`` is the quality of the best grasp when none was usable (for the failure message;
    returned, not left on the function: a stale one named the previous object's figures)."""
    if settings.grasp_library:
        return _library_grasp(obj, side, rng, settings, library if library is not None else default_library())
    from hoi_core.grasp import synthesize_grasps

    grasps = synthesize_grasps(obj, n=settings.grasp_candidates, rng=rng,
                               hand_model=_hand_model(side, settings.mano), side=side, fast=settings.grasp_fast)
    for g in grasps:
        if _grasp_quality(g).get("passes_goals"):
            return g, {}
    best = _grasp_quality(grasps[0]) if grasps else {}
    if settings.grasp_require_goals:
        return None, best
    for g in grasps:
        if grasp_acceptable(_grasp_quality(g), False):
            return g, {}
    return None, best


def _grasp_quality(g) -> dict:
    q = g.get("quality") if isinstance(g, dict) else getattr(g, "quality", None)
    if q is None:
        return {}
    if not isinstance(q, dict):
        q = q.to_dict() if hasattr(q, "to_dict") else dict(vars(q))
    return {str(k): (float(v) if isinstance(v, (float, np.floating)) else
                     int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool) else v)
            for k, v in q.items() if isinstance(v, (int, float, np.number, bool, str))}


def pose_hand(side: str, params: dict, mano: str | None = None):
    """Vertices (V,3), joints (21,3) of the hand model (built-in, or MANO's from ``mano``) for
    ``params`` in the params' frame, the frame's wrist transform ``xTh`` (4×4), faces, and the
    rest-pose wrist position J0."""
    import torch

    from hoi_core.hand import frames

    model = _hand_model(side, mano)
    t = {k: torch.tensor(np.asarray(v, np.float32))[None] for k, v in params.items()}
    with torch.no_grad():
        out = model(**t)
        xTh = frames.wTh(model, t["global_orient"], t["betas"], t["transl"])
        rest = model(betas=t["betas"])
    return (out.vertices[0].double().numpy(), out.joints[0].double().numpy(), xTh[0].double().numpy(),
            np.asarray(model.faces, np.int64), rest.joints[0, 0].double().numpy())


def params_to_world(params: dict, wTx: np.ndarray, J0: np.ndarray) -> dict:
    """Re-express MANO-style parameters given in frame x in frame w (``wTx`` rigid): the
    rotation composes with the global orientation about the root joint J0 (rest pose)."""
    R, t = wTx[:3, :3], wTx[:3, 3]
    go = _matrix_to_rotvec(R @ _rotvec_to_matrix(params["global_orient"]))
    tr = R @ (J0 + params["transl"]) + t - J0
    return {"global_orient": go, "hand_pose": params["hand_pose"], "betas": params["betas"], "transl": tr}
