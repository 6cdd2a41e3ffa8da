"""Procedural objects: watertight, sizes in the documented ranges, deterministic, identified."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoi_core.errors import InputError
from hoi_core.objects import (CATEGORIES, MAX_FACES, OBMAN_CATEGORIES, UNSEEN_CATEGORIES,
                              sample_object, sample_objects)
from hoi_core.objects.procedural import RANGES


def test_registry():
    assert len(OBMAN_CATEGORIES) == 8
    assert set(OBMAN_CATEGORIES) == {"bottle", "bowl", "can", "jar", "knife", "cellphone", "camera",
                                     "remote_control"}
    assert len(UNSEEN_CATEGORIES) >= 6
    assert not set(OBMAN_CATEGORIES) & set(UNSEEN_CATEGORIES)
    assert set(RANGES) == set(CATEGORIES)


@pytest.mark.parametrize("category", CATEGORIES)
def test_watertight_sizes_ground(category):
    r = RANGES[category]
    for seed in range(5):
        obj = sample_object(category, np.random.default_rng(seed))
        m = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
        assert m.is_watertight and m.is_winding_consistent, (category, seed)
        assert m.volume > 0 and obj.volume == pytest.approx(m.volume, rel=1e-6)
        assert m.body_count == 1, (category, seed, m.body_count)
        assert 1000 <= len(obj.faces) <= MAX_FACES, (category, len(obj.faces))
        ext = np.sort(obj.extents)[::-1]
        assert r["max"][0] <= ext[0] <= r["max"][1], (category, seed, ext)
        assert r["min"][0] <= ext[2] <= r["min"][1], (category, seed, ext)
        # frame o: resting on z = 0, x-y bounding box centred
        lo, hi = obj.vertices.min(0), obj.vertices.max(0)
        assert lo[2] == pytest.approx(0.0, abs=1e-9)
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert obj.category == category and obj.id.startswith(category + "_")
        assert obj.split == ("obman" if category in OBMAN_CATEGORIES else "unseen")


def test_deterministic_and_varied():
    for category in CATEGORIES:
        a = sample_object(category, np.random.default_rng(7))
        b = sample_object(category, 7)
        assert a.id == b.id
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        c = sample_object(category, 8)
        assert c.id != a.id
        assert not (a.vertices.shape == c.vertices.shape and np.allclose(a.vertices, c.vertices))


def test_sample_objects_and_errors():
    objs = sample_objects(["can", "ball"], n_per_category=2, seed=1)
    assert [o.category for o in objs] == ["can", "can", "ball", "ball"]
    assert len({o.id for o in objs}) == 4
    with pytest.raises(InputError, match="unknown object category 'teapot'"):
        sample_object("teapot", 0)
    with pytest.raises(TypeError):
        sample_object("can", "seed")


def test_manifest_is_json():
    import json

    m = sample_object("camera", 3).manifest()
    back = json.loads(json.dumps(m))
    assert back["category"] == "camera" and back["n_faces"] > 0 and back["volume_cm3"] > 0
