"""Outputs get the modes the user's umask asks for, not tempfile's 0600/0700 (field report,
issue 17 item 10): checkpoints, SceneSpecs and meshes, result folders, planned frames."""
from __future__ import annotations

import os
import stat

import numpy as np
import pytest


def _mode(p):
    return stat.S_IMODE(os.stat(p).st_mode)


def test_atomic_writes_follow_the_umask(tmp_path, umask_022):
    from hoi_core import atomic

    atomic.write_text(tmp_path / "a.txt", "x")
    d = atomic.temp_dir(tmp_path, ".t-")
    assert _mode(tmp_path / "a.txt") == 0o644 and _mode(d) == 0o755
    os.umask(0o077)
    atomic.write_bytes(tmp_path / "b.bin", b"y")
    assert _mode(tmp_path / "b.bin") == 0o600
    assert sorted(os.listdir(tmp_path)) == sorted(["a.txt", "b.bin", os.path.basename(d)])   # no temporaries


def test_a_failed_write_leaves_nothing(tmp_path):
    from hoi_core import atomic

    def boom(tmp):
        open(tmp, "wb").write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic.write_with(tmp_path / "c.bin", boom)
    assert os.listdir(tmp_path) == []


def test_checkpoints_specs_meshes_and_results_are_0644(tmp_path, umask_022):
    import torch

    from hoi_core.models.checkpoint import atomic_save_tensors
    from hoi_core.objects.io import save_npz
    from hoi_core.result import atomic_dir
    from hoi_core.scene import spec as S

    atomic_save_tensors({"w": torch.zeros(2)}, tmp_path / "m.safetensors")
    sp = S.example_spec(tmp_path / "scene", n_cameras=1, width=32, height=24)
    S.save(sp, tmp_path / "scene" / "scene.json")
    save_npz(np.zeros((3, 3)), np.array([[0, 1, 2]]), tmp_path / "mesh.npz")
    for p in ("m.safetensors", "scene/scene.json", "mesh.npz"):
        assert _mode(tmp_path / p) == 0o644, p
    tmp, commit = atomic_dir(tmp_path / "result", overwrite=False)     # result folders, exports, imports
    (tmp / "result.json").write_text("{}")
    commit()
    assert _mode(tmp_path / "result") == 0o755
