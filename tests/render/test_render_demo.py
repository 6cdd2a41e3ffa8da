"""End to end on render_jobs/jobs/demo.toml: `hoi render` (plan + render in a child process)
equals `hoi plan` + `python -m render_jobs`, and the dataset passes `hoi dataset check`."""
from __future__ import annotations

import filecmp
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hoi_core.data.check import check_dataset
from hoi_core.data.reader import Dataset

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO = os.path.join(REPO, "render_jobs", "jobs", "demo.toml")


def _run(args, **kw):
    r = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300, **kw)
    assert r.returncode == 0, (r.stdout[-1500:], r.stderr[-3000:])
    return r


@pytest.mark.slow
def test_demo_job_end_to_end(tmp_path):
    """Plans once (grasp synthesis dominates the time), then renders the same plan twice."""
    import shutil

    a, b = tmp_path / "a", tmp_path / "b"
    _run([sys.executable, "-m", "hoi_core", "plan", DEMO, "--out", str(a), "--no-progress"])
    shutil.copytree(a, b)
    # hoi render finds every frame planned (skips planning) and renders in a child process
    r = _run([sys.executable, "-m", "hoi_core", "render", DEMO, "--out", str(a), "--no-progress"])
    assert "already planned 2" in r.stderr
    _run([sys.executable, "-m", "render_jobs", str(b), "--no-progress"])
    assert check_dataset(a) == []
    ds = Dataset(a)
    plan = json.loads((a / "plan.json").read_text())
    assert sorted(ds.ids) == sorted(f["id"] for f in plan["frames"]) and len(ds) >= 1
    for fa in sorted((a / "frames").rglob("*")):
        if fa.is_file():
            fb = b / fa.relative_to(a)
            assert filecmp.cmp(fa, fb, shallow=False), fa.relative_to(a)
    n_on_hand = n_total = 0
    for fr in ds:
        assert fr.annotations["hand"]["hand_pose"] == fr.scene["hand"]["hand_pose"]
        for v in fr.views:
            assert (v.mask == 1).sum() > 0, f"hand not visible in {fr.id} view {v.index}"
            for (u, vv), z, inside in zip(v.joints2d, v.annotation["joints_z"], v.annotation["joints_in_image"]):
                if not inside:
                    continue
                r, c = int(np.floor(vv)), int(np.floor(u))
                n_total += 1
                near = v.mask[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
                if v.mask[r, c] == 1:
                    n_on_hand += 1
                elif (near == 1).any():
                    pass  # fingertip keypoints lie on the surface: allow the silhouette pixel next to it
                else:  # off the hand mask: hidden behind something, or a fingertip touching it (1 cm)
                    assert 0 < v.depth[r, c] < z + 0.01, (fr.id, v.index, u, vv, v.mask[r, c])
    assert n_total > 0 and n_on_hand / n_total > 0.5
