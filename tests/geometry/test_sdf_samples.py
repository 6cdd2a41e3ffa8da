"""Exact point SDFs and the per-frame SDF samples of iHOI (hoi dataset sdf-samples)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from hoi_core.errors import InputError
from hoi_core.geometry.sdf import exact_unsigned_distance, points_sdf
from hoi_core.geometry.sdf_samples import (load_frame_samples, process_dataset, sample_mesh, samples_filename,
                                           write_frame_samples)


def _box(extents=(0.06, 0.04, 0.08), at=(0.1, 0.0, -0.02)):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(at)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _box_sdf(p, extents, at):
    q = np.abs(p - np.asarray(at)) - np.asarray(extents) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def test_points_sdf_matches_brute_force_and_the_analytic_box():
    ext, at = (0.06, 0.04, 0.08), (0.1, 0.0, -0.02)
    v, f = _box(ext, at)
    rng = np.random.default_rng(0)
    p = np.asarray(at) + rng.uniform(-0.09, 0.09, (3000, 3))
    s = points_sdf(v, f, p)
    assert np.allclose(np.abs(s), exact_unsigned_distance(p, v, f), atol=1e-9)
    assert np.allclose(s, _box_sdf(p, ext, at), atol=1e-9)
    ico = trimesh.creation.icosphere(3, 0.05)
    p2 = rng.uniform(-0.1, 0.1, (2000, 3))
    s2 = points_sdf(ico.vertices, ico.faces, p2)
    assert np.abs(np.abs(s2) - exact_unsigned_distance(p2, ico.vertices, ico.faces)).max() <= 1e-3 + 1e-12
    assert np.mean((s2 < 0) == (np.linalg.norm(p2, axis=1) < 0.05)) > 0.995   # the faceted sphere


def test_samples_lie_in_the_band_and_cover_the_grid():
    ext, at = (0.06, 0.04, 0.08), (0.1, 0.0, -0.02)
    v, f = _box(ext, at)
    s = sample_mesh(v, f, n=4000, near_frac=0.95, band=0.02, seed=3)
    n_near = s["n_near"]
    assert n_near == 3800 and s["points"].shape == (4000, 3) and s["points"].dtype == np.float32
    assert np.abs(s["sdf"][:n_near]).max() <= 0.02 + 1e-6
    assert np.allclose(s["sdf"], _box_sdf(s["points"].astype(np.float64), ext, at), atol=1e-5)
    assert 0.3 < np.mean(s["sdf"][:n_near] < 0) < 0.7            # both sides of the surface
    uni = s["points"][n_near:]
    assert np.all(np.abs(uni - np.array([0.06, 0.0, -0.03])) <= 0.16 + 1e-6)
    again = sample_mesh(v, f, n=4000, seed=3)
    assert np.array_equal(again["points"], s["points"])          # seeded


def _frame(root, i, wTh):
    fd = root / "frames" / f"{i:06d}"
    (fd / "meshes").mkdir(parents=True)
    v, f = _box()
    vw = v @ wTh[:3, :3].T + wTh[:3, 3]
    trimesh.Trimesh(vw, f, process=False).export(fd / "meshes" / "object.ply", encoding="binary")
    (fd / "annotations.json").write_text(json.dumps({"hand": {"wTh": wTh.tolist()}}))
    return fd


def test_frame_samples_are_in_the_hand_frame_and_written_atomically(tmp_path):
    wTh = np.eye(4)
    wTh[:3, :3] = trimesh.transformations.rotation_matrix(0.8, [0.2, 1, 0.3])[:3, :3]
    wTh[:3, 3] = [0.4, -0.3, 0.9]
    good = _frame(tmp_path, 0, wTh)
    bad = _frame(tmp_path, 1, wTh)
    (bad / "meshes" / "object.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n")
    rep = process_dataset([good, bad], n=1000, progress=False)
    assert rep["done"] == 1 and [fid for fid, _ in rep["failed"]] == ["000001"]
    assert "object.ply" in rep["failed"][0][1]
    s = load_frame_samples(good / samples_filename(1000), 1000)
    ext, at = (0.06, 0.04, 0.08), (0.1, 0.0, -0.02)
    assert np.allclose(s["sdf"], _box_sdf(s["points"].astype(np.float64), ext, at), atol=1e-5)
    assert sorted(p.name for p in good.iterdir()) == ["annotations.json", "meshes", samples_filename(1000)]
    assert not (bad / samples_filename(1000)).exists()
    again = process_dataset([good], n=1000, progress=False)
    assert again["skipped"] == 1 and again["done"] == 0
    (good / samples_filename(1000)).write_bytes(b"not an npz")
    with pytest.raises(InputError, match="unreadable SDF samples"):
        load_frame_samples(good / samples_filename(1000))
    with pytest.raises(InputError, match="--n"):
        process_dataset([good], n=5)
    write_frame_samples(good, 1000)
    assert load_frame_samples(good / samples_filename(1000), 1000)["n_near"] == 950
