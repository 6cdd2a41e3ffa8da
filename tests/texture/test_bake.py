"""Texture baking: a box seen by synthetic cameras bakes back its known colours; a texel hidden by
another mesh never takes that view's colour; unseen texels and gutters are filled; bad input errors."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.errors import InputError
from hoi_core.result import Mesh
from hoi_core.texture.atlas import unwrap
from hoi_core.texture.bake import BakeView, bake, push_pull, texels
from texture_synth import box, intrinsics, look_at, render, smooth

K = intrinsics()


def ring(n=6, els=(-0.5, 0.6), r=0.4, target=(0, 0, 0)):
    out = []
    for az in np.linspace(0, 2 * np.pi, n, endpoint=False):
        for el in els:
            eye = np.asarray(target) + r * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
            out.append(look_at(eye, target))
    return out


def texel_points(m: Mesh, size: int):
    pix, tri, bary = texels(m, size)
    return pix, np.einsum("ij,ijk->ik", bary, m.vertices.astype(float)[m.faces[tri]])


def test_unwrap_splits_seams_and_fills_the_square():
    cube = box(n=4)
    m = unwrap(cube, 256)
    assert m.uv.shape == (len(m.vertices), 2) and m.vmap.shape == (len(m.vertices),)
    assert len(m.vertices) > len(cube.vertices)                      # seams split
    np.testing.assert_allclose(m.vertices, cube.vertices[m.vmap])    # vmap gives the original vertex
    assert m.uv.min() >= 0 and m.uv.max() <= 1
    assert m.uv.max(0).max() > 0.85                                  # charts scaled to fill the texture
    pix, tri, _ = texels(m, 256)
    assert len(pix) > 0.4 * 256 * 256
    # welding the seams gives the original triangles back, face for face
    w = m.welded()
    np.testing.assert_allclose(w.vertices[w.faces], cube.vertices[cube.faces])


def test_box_bakes_back_its_known_colours():
    cube = box(n=6)
    m = unwrap(cube, 256)
    views = []
    for T in ring():
        img, _ = render([(cube, smooth)], K, T, 128, 128)
        views.append(BakeView(K, T, img))
    tex, stats = bake({"obj": m}, views, 256)
    st = stats["obj"]
    assert st.seen == st.texels > 0 and len(st.per_view) == len(views)
    pix, P = texel_points(m, 256)
    got = tex["obj"].reshape(-1, 3)[pix] / 255.0
    err = np.abs(got - smooth(P)).max(1)
    assert np.median(err) < 0.01 and np.percentile(err, 99) < 0.05
    # gutters are filled from the charts (no black texels in a texture whose colours are all > 0.1)
    assert tex["obj"].min() > 0.1 * 255


def test_hidden_texels_never_take_the_occluders_colour():
    obj = box(half=(0.06, 0.06, 0.06), n=6)
    occ = box(half=(0.02, 0.02, 0.02), n=2, centre=(0.0, -0.1, 0.0))   # a small box in front of one face
    red = lambda p: np.tile([0.8, 0.2, 0.2], (len(p), 1))
    green = lambda p: np.tile([0.1, 0.9, 0.1], (len(p), 1))
    m_obj, m_occ = unwrap(obj, 256), unwrap(occ, 128)
    views = []
    for T in ring(n=8, els=(0.0, 0.4), r=0.45):
        img, _ = render([(obj, red), (occ, green)], K, T, 128, 128)
        views.append(BakeView(K, T, img))
    # outlier=1: no robust rejection, so a single leaking sample would show in the blend
    tex, stats = bake({"obj": m_obj, "occ": m_occ}, views, 256, outlier=1.0)
    pix, P = texel_points(m_obj, 256)
    got = tex["obj"].reshape(-1, 3)[pix] / 255.0
    assert got[:, 1].max() < 0.25, "an object texel took colour from a view where the occluder hides it"
    # the cameras (elevation 0 and 0.4 rad) see every face but the bottom one
    assert 0.7 * stats["obj"].texels < stats["obj"].seen < stats["obj"].texels
    assert np.abs(got - [0.8, 0.2, 0.2]).max() < 0.05     # the bottom face is filled from its neighbours
    pix_o, _ = texel_points(m_occ, 128)
    assert np.abs(tex["occ"].reshape(-1, 3)[pix_o] / 255.0 - [0.1, 0.9, 0.1]).max() < 0.05


def test_robust_blend_drops_a_view_with_wrong_colours():
    cube = box(n=4)
    m = unwrap(cube, 128)
    views = []
    for i, T in enumerate(ring()):
        img, _ = render([(cube, smooth)], K, T, 128, 128)
        if i == 0:
            img = np.tile([1.0, 0.0, 1.0], (128, 128, 1))   # a view whose pixels are all wrong
        views.append(BakeView(K, T, img))
    tex, stats = bake({"obj": m}, views, 128)
    pix, P = texel_points(m, 128)
    err = np.abs(tex["obj"].reshape(-1, 3)[pix] / 255.0 - smooth(P)).max(1)
    assert np.median(err) < 0.01
    assert stats["obj"].rejected >= 0.9 * stats["obj"].per_view[0]
    tex_plain, _ = bake({"obj": m}, views, 128, outlier=1.0)
    err_plain = np.abs(tex_plain["obj"].reshape(-1, 3)[pix] / 255.0 - smooth(P)).max(1)
    assert err.mean() < 0.5 * err_plain.mean()   # texels seen by only two views may still side with it


def test_unseen_part_gets_flat_colour_and_unseen_texels_are_filled():
    cube = box(n=4)
    m = unwrap(cube, 64)
    T = look_at((0.4, 0, 0))
    img, _ = render([(cube, smooth)], K, T, 128, 128)
    tex, st = bake({"obj": m}, [BakeView(K, T, img)], 64)
    assert 0 < st["obj"].seen < st["obj"].texels        # one view sees one face only
    # a camera looking away sees nothing: flat colour
    away = look_at((0.4, 0, 0), (0.8, 0, 0))
    tex2, st2 = bake({"obj": m}, [BakeView(K, away, img)], 64)
    assert st2["obj"].seen == 0 and len(np.unique(tex2["obj"].reshape(-1, 3), axis=0)) == 1


def test_push_pull_fills_holes_and_keeps_known_texels():
    rng = np.random.default_rng(0)
    img = np.zeros((37, 50, 3), np.float32)
    known = rng.random((37, 50)) < 0.05
    img[known] = [0.2, 0.4, 0.6]
    out = push_pull(img, known)
    np.testing.assert_allclose(out[known], img[known])
    np.testing.assert_allclose(out[~known], np.broadcast_to([0.2, 0.4, 0.6], out[~known].shape), atol=1e-5)
    with pytest.raises(InputError):
        push_pull(img, np.zeros_like(known))


def test_bad_input_is_reported():
    cube = box(n=2)
    with pytest.raises(InputError, match="uv"):
        bake({"obj": cube}, [BakeView(K, np.eye(4), np.zeros((8, 8, 3)))], 32)
    with pytest.raises(InputError, match="mask"):
        BakeView(K, np.eye(4), np.zeros((8, 8, 3)), {"obj": np.zeros((4, 4), bool)})
    with pytest.raises(InputError, match="image"):
        BakeView(K, np.eye(4), np.zeros((8, 8)))
    with pytest.raises(InputError, match=r"in \[16, 8192\]"):
        unwrap(cube, 8)
    with pytest.raises(InputError, match="nothing to bake"):
        bake({}, [], 32)
