"""Prior-guided refinement (hoi_core.prior.guided, issue 14 item 6) on the synthetic hand + box scene of
tests/estimate: the hull's free space stays empty exactly, the prior's score improves, bad input is refused."""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "estimate"))
from estimate_scene import make_scene, views_of  # noqa: E402


@pytest.fixture(scope="module")
def setup():
    from hoi_core.estimate.hull import occlusion_hull
    from hoi_core.prior.sample import load_prior

    model, _ = load_prior()
    model.eval()
    sc = make_scene()
    sel = [0, 3]                                    # two views: a loose hull, the case the prior is for
    views = [views_of(sc)[i] for i in sel]
    hull = occlusion_hull(views, sc["wTh"], sc["grid"], hand_depth=[sc["hand_depth"][i] for i in sel])
    return model, sc, hull


def test_refine_respects_free_space_and_lowers_the_prior_loss(setup):
    from hoi_core.models.resolver import free_space
    from hoi_core.prior.guided import GuidedSettings, refine

    model, sc, hull = setup
    tsdf0 = hull.tsdf(model.cfg.trunc)
    out = refine(model, tsdf0, hull, np.zeros(45), category="box", settings=GuidedSettings(steps=12), seed=0)
    free = free_space(hull)
    assert free.any() and (out["tsdf"][free] > 0).all()          # carved: free space is never object
    assert out["tsdf"].shape == tsdf0.shape and out["tsdf"].dtype == np.float32
    before, after = out["losses_init"], out["losses"]
    assert after["prior_obj"] + after["prior_hand"] < before["prior_obj"] + before["prior_hand"]
    assert np.abs(out["hand_pose"]).max() > 0                    # θ moved ...
    from hoi_core.hand import limits
    np.testing.assert_allclose(limits.clamp(out["hand_pose"]), out["hand_pose"], atol=1e-6)  # ... within limits
    assert (out["tsdf"] < 0).sum() > 0.5 * (tsdf0 < 0).sum()     # the object is still there


def test_refine_object_only_keeps_the_hand(setup):
    from hoi_core.prior.guided import GuidedSettings, refine

    model, _, hull = setup
    th = np.full(45, 0.05)
    st = GuidedSettings(steps=2, refine_hand=False)
    out = refine(model, hull.tsdf(model.cfg.trunc), hull, th, settings=st, seed=3)
    np.testing.assert_allclose(out["hand_pose"], th, atol=1e-7)
    again = refine(model, hull.tsdf(model.cfg.trunc), hull, th, settings=st, seed=3)
    np.testing.assert_array_equal(again["tsdf"], out["tsdf"])           # the same seed, the same result


def test_refine_input_errors(setup):
    from hoi_core.errors import InputError
    from hoi_core.estimate.hull import occlusion_hull
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.prior.guided import GuidedSettings, refine

    model, sc, hull = setup
    with pytest.raises(InputError, match="shape"):
        refine(model, np.zeros((32, 32, 32)), hull, np.zeros(45))
    small = occlusion_hull(views_of(sc)[:2], sc["wTh"], hand_grid(32), hand_depth=sc["hand_depth"][:2])
    with pytest.raises(InputError, match="hull is on"):
        refine(model, hull.tsdf(), small, np.zeros(45))
    with pytest.raises(InputError, match="steps"):
        GuidedSettings(steps=0).check()
    with pytest.raises(InputError, match="t_min"):
        GuidedSettings(t_min=0.6, t_max=0.5).check()
    with pytest.raises(InputError, match="category"):
        refine(model, hull.tsdf(), hull, np.zeros(45), category="spaceship")
