"""A tiny rendered dataset (real bpy render of hoi_core.scene.spec.example_spec scenes)."""
from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory):
    from hoi_core.scene import spec as S
    from render_jobs import job

    root = tmp_path_factory.mktemp("dataset")
    frames = []
    for k in range(2):
        fid = f"{k:06d}"
        d = root / "plan" / fid
        sp = S.example_spec(d, n_cameras=2, width=64, height=48)
        sp["id"], sp["seed"], sp["render"]["samples"] = fid, k, 2
        S.save(sp, d / "scene.json")
        frames.append({"id": fid, "index": k, "split": ["train", "val"][k], "scene": f"plan/{fid}/scene.json"})
    (root / "plan.json").write_text(json.dumps({"format": "hoi-plan", "version": 1, "frames": frames}))
    s = job.render_job(str(root), progress=False)
    assert s["rendered"] == 2, s
    return root
