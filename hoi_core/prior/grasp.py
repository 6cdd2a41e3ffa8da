"""``hoi grasp --method ghop``: grasp synthesis with the G-HOP prior's proposals (docs/ghop.md).

Each round of :func:`hoi_core.grasp.synthesize_grasps` asks :func:`ghop_proposals` for its ``B`` candidates:
``oversample × B`` SDS runs (:func:`hoi_core.prior.sds.propose`) from random object rotations near the palm,
ranked by the prior's loss over timesteps, the ``B`` best kept. The synthesiser then optimises, scores and
simulates them exactly as it does its own approach-direction candidates, so both methods are compared on the
same objective and the same physics (``bench/grasp.py``).

The prior is right-handed (its training grasps are): a left hand is refused rather than silently mirrored.
"""
from __future__ import annotations

import time

import numpy as np

from hoi_core.errors import InputError


def ghop_proposals(model, vertices, faces, category: str | None, hand_model, betas=None, settings=None,
                   oversample: int = 2, stats: dict | None = None):
    """The ``proposals`` callable of :func:`hoi_core.grasp.synthesize_grasps` for one object."""
    import torch

    from hoi_core.grasp.sdf_grid import ObjectSDF
    from hoi_core.prior.sds import SDSSettings, propose, to_object_frame

    if getattr(hand_model, "side", "right") != "right":
        raise InputError("--method ghop: the prior was trained on right hands; use --side right")
    if getattr(hand_model, "name", "builtin") != "builtin":
        raise InputError("--method ghop: the prior's hand field is the built-in hand's; drop --mano")
    st = settings or SDSSettings()
    sdf = ObjectSDF(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    be = np.zeros(10) if betas is None else np.asarray(betas, np.float64).reshape(-1, 10)[0]
    with torch.no_grad():
        J0 = hand_model.rest_joints(torch.tensor(be[None], dtype=torch.float32))[0, 0].double().numpy()
    stats = stats if stats is not None else {}

    def proposals(B: int, rng: np.random.Generator, rnd: int):
        t0 = time.perf_counter()
        k = max(B, int(oversample) * B)
        out = propose(model, vertices, faces, category, k, rng, st, sdf=sdf, betas=be)
        order = np.argsort(out["rank_loss"])[:B]
        go, tr = zip(*(to_object_frame(out["hTo"][i], J0) for i in order))
        stats.setdefault("sds_s", []).append(time.perf_counter() - t0)
        stats.setdefault("rank_loss", []).append([float(out["rank_loss"][i]) for i in order])
        names = [f"sds{i}" for i in order]
        return (np.asarray(go), np.asarray(tr), out["hand_pose"][order], names, ["ghop"] * B)

    return proposals


def synthesize_ghop(object_mesh, category: str | None, n: int = 5, rng=None, hand_model=None,
                    checkpoint=None, fast: bool = False, simulate: bool = True, settings=None,
                    oversample: int = 2, volume: bool = True, betas=None):
    """:func:`hoi_core.grasp.synthesize_grasps` with the prior's proposals; returns (grasps, stats)."""
    from hoi_core.grasp import synthesize_grasps
    from hoi_core.hand import HandModel
    from hoi_core.prior.sample import category_index, load_prior

    if category is not None:
        category_index(category)
    model, meta = load_prior(checkpoint)
    hm = hand_model if hand_model is not None else HandModel.builtin("right")
    if hasattr(object_mesh, "vertices") and hasattr(object_mesh, "faces"):
        ov, of = np.asarray(object_mesh.vertices, np.float64), np.asarray(object_mesh.faces, np.int64)
    else:
        ov, of = (np.asarray(a) for a in object_mesh)
    stats: dict = {"checkpoint_step": int(meta["info"].get("step", 0))}
    props = ghop_proposals(model, ov, of, category, hm, betas=betas, settings=settings, oversample=oversample,
                           stats=stats)
    grasps = synthesize_grasps((ov, of), n=n, rng=rng, hand_model=hm, fast=fast, simulate=simulate,
                               volume=volume, proposals=props, betas=betas)
    return grasps, stats
