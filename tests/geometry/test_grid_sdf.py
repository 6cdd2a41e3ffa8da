"""Grid, TSDF (vs analytic spheres and a brute-force reference) and marching cubes."""
import numpy as np
import pytest
import trimesh

from hoi_core.errors import InputError
from hoi_core.geometry.grid import HAND_GRID, GridSpec, hand_grid
from hoi_core.geometry.marching import grid_to_mesh
from hoi_core.geometry.sdf import (exact_unsigned_distance, inside_mask, mesh_to_tsdf,
                                   tsdf_reference)

C = np.array([0.06, 0.0, -0.03])


def test_grid_definition():
    g = hand_grid(32)
    assert g.voxel == pytest.approx(0.01)
    np.testing.assert_allclose(g.lower, C - 0.16)
    p = g.points()
    assert p.shape == (32, 32, 32, 3)
    np.testing.assert_allclose(p[0, 0, 0], C - 0.16 + 0.005)
    np.testing.assert_allclose(p[3, 5, 7], g.index_to_point([3, 5, 7]))
    np.testing.assert_allclose(g.point_to_index(p[3, 5, 7]), [3, 5, 7], atol=1e-9)
    np.testing.assert_allclose(g.points(flat=True)[5 * 32 * 32 + 2], p[5, 0, 2])
    n = np.array([1.0, -1.0, 1.0, 1.0])
    np.testing.assert_allclose(g.hTn() @ n, [*(C + [0.16, -0.16, 0.16]), 1.0])
    np.testing.assert_allclose(g.nTh() @ g.hTn(), np.eye(4), atol=1e-12)
    assert GridSpec.from_dict(g.to_dict()) == g
    assert HAND_GRID.res == 64 and HAND_GRID.side == 0.32
    with pytest.raises(ValueError):
        GridSpec(1)


def test_tsdf_sphere_matches_analytic():
    g = hand_grid(32)
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.08)
    m.apply_translation(C)
    sdf = mesh_to_tsdf(m.vertices, m.faces, g, trunc=0.03)
    assert sdf.shape == (32, 32, 32) and sdf.dtype == np.float32
    r = np.linalg.norm(g.points() - C, axis=-1)
    analytic = np.clip(r - 0.08, -0.03, 0.03)
    # icosphere chords sit inside the sphere by at most ~0.3 mm at this subdivision
    assert np.abs(sdf - analytic).max() < 0.0006
    assert np.all(np.sign(sdf[np.abs(analytic) > 0.001]) == np.sign(analytic[np.abs(analytic) > 0.001]))
    assert sdf.max() == np.float32(0.03) and sdf.min() == np.float32(-0.03)


@pytest.mark.parametrize("sign", ["auto", "parity", "winding"])
def test_tsdf_matches_brute_force_on_small_mesh(sign):
    g = GridSpec(16, center=(0.0, 0.0, 0.0), side=0.2)
    m = trimesh.creation.torus(0.05, 0.02, major_sections=24, minor_sections=12)
    m.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 1, 0]))
    fast = mesh_to_tsdf(m.vertices, m.faces, g, trunc=0.03, sign=sign)
    ref = tsdf_reference(m.vertices, m.faces, g, trunc=0.03, sign="parity")
    assert np.abs(fast - ref).max() <= 0.25 * g.voxel
    assert np.mean(np.abs(fast - ref) < 1e-6) > 0.99            # almost every voxel exact
    assert np.all(np.sign(fast[np.abs(ref) > 1e-4]) == np.sign(ref[np.abs(ref) > 1e-4]))


def test_exact_distance_brute_force_is_exact():
    tri_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    tri_f = np.array([[0, 1, 2]])
    pts = np.array([[0.2, 0.2, 0.5], [-1, -1, 0], [2, 0, 0], [0.5, 0.5, 0], [1, 1, 1]])
    d = exact_unsigned_distance(pts, tri_v, tri_f)
    np.testing.assert_allclose(d, [0.5, np.sqrt(2), 1.0, 0.0, np.sqrt(0.5 + 1.0)], atol=1e-12)


def test_open_mesh_sign_with_winding_number():
    g = GridSpec(24, center=(0, 0, 0), side=0.3)
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    keep = np.ones(len(m.faces), bool)
    keep[:3] = False                       # punch a small hole
    v, f = m.vertices, m.faces[keep]
    sdf = mesh_to_tsdf(v, f, g, trunc=0.03)          # auto -> winding (not watertight)
    r = np.linalg.norm(g.points(), axis=-1)
    sure = np.abs(r - 0.1) > 0.01
    assert np.all((sdf[sure] < 0) == (r[sure] < 0.1))
    assert inside_mask(v, f, np.zeros((1, 3)), method="winding")[0]


def test_mesh_outside_grid_and_bad_input():
    g = hand_grid(16)
    m = trimesh.creation.icosphere(2, radius=0.02)
    m.apply_translation([5.0, 5.0, 5.0])
    sdf = mesh_to_tsdf(m.vertices, m.faces, g)
    assert np.all(sdf == np.float32(0.02))
    with pytest.raises(InputError, match="NaN"):
        mesh_to_tsdf(np.full((3, 3), np.nan), [[0, 1, 2]], g)
    with pytest.raises(InputError, match="empty"):
        mesh_to_tsdf(np.zeros((0, 3)), np.zeros((0, 3), int), g)
    with pytest.raises(InputError, match="trunc"):
        mesh_to_tsdf(m.vertices, m.faces, g, trunc=0.001)


def test_marching_cubes_roundtrip_metric_coordinates():
    g = hand_grid(48)
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.07)
    m.apply_translation(C + [0.01, -0.02, 0.0])
    sdf = mesh_to_tsdf(m.vertices, m.faces, g)
    res = grid_to_mesh(sdf, g)
    assert res.ok and res.n_components == 1
    r = np.linalg.norm(res.vertices - (C + [0.01, -0.02, 0.0]), axis=1)
    assert abs(r.mean() - 0.07) < 0.001
    tm = res.to_trimesh()
    assert tm.is_watertight and tm.volume > 0           # outward orientation
    # normals point outward
    assert np.mean(np.einsum("ij,ij->i", res.normals, res.vertices - (C + [0.01, -0.02, 0.0]))) > 0


def test_marching_cubes_largest_component_and_empty():
    g = hand_grid(40)
    p = g.points()
    two = np.minimum(np.linalg.norm(p - C, axis=-1) - 0.06,
                     np.linalg.norm(p - (C + [0.11, 0.11, 0.11]), axis=-1) - 0.02)
    full = grid_to_mesh(two, g)
    big = grid_to_mesh(two, g, largest_component=True)
    assert full.n_components == 2 and big.ok and len(big.faces) < len(full.faces)
    assert np.linalg.norm(big.vertices - C, axis=1).max() < 0.07
    empty = grid_to_mesh(np.ones(g.shape), g)
    assert not empty.ok and empty.empty and "no surface" in empty.reason
    nan = grid_to_mesh(np.full(g.shape, np.nan), g)
    assert not nan.ok and "finite" in nan.reason
    with pytest.raises(InputError):
        grid_to_mesh(np.ones((3, 3, 3)), g)
