"""One reading of a spec's pictures and one exporter of scikit-image's (field report D7): the
planner (Pillow) and the renderer (its own PNG writer) write the same pixels, and a texture given
as a file is left to the spec (the planner's old copy failed on it)."""
from __future__ import annotations

import numpy as np
from PIL import Image

from hoi_core.scene import textures
from hoi_core.scene.plan import export_textures


def _spec(*images, world=None):
    mats = [{"texture": {"kind": "image", "image": im}} for im in images]
    return {"hand": {"material": {"texture": {"kind": "image", "image": None}}}, "object": {"material": {}},
            "distractors": [{"material": m} for m in mats], "table": {"material": {"texture": {"kind": "noise"}}},
            "world": {"image": world}}


def test_refs_and_one_exporter_for_planner_and_renderer(tmp_path):
    from render_jobs import job

    spec = _spec("skimage:logo", "skimage:camera", "textures/wood.png", world="skimage:camera")
    assert textures.texture_refs(spec) == {"skimage:logo", "skimage:camera", "textures/wood.png"}
    assert job.texture_refs is textures.texture_refs
    planned = export_textures(spec, str(tmp_path / "plan"))
    assert sorted(p.rsplit("/", 1)[1] for p in planned) == ["camera.png", "logo.png"]
    assert export_textures(spec, str(tmp_path / "plan")) == []  # once
    job.ensure_textures(spec, str(tmp_path / "render"))
    for name in ("logo", "camera"):
        a = np.asarray(Image.open(tmp_path / "plan" / f"{name}.png"))
        b = np.asarray(Image.open(tmp_path / "render" / f"{name}.png"))
        assert a.shape == b.shape == textures.skimage_picture(name).shape and a.shape[2] == 3
        assert np.array_equal(a, b) and np.array_equal(a, textures.skimage_picture(name))
