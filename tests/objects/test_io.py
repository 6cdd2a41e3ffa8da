"""User meshes: formats, repair to a closed surface, normalisation, clear errors, atomic writes."""
from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from hoi_core.cli.main import main
from hoi_core.errors import InputError
from hoi_core.objects import io, sample_object


@pytest.fixture(scope="module")
def mug():
    return sample_object("mug", 1)


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "off"])
def test_formats_round_trip(tmp_path, mug, ext):
    p = tmp_path / f"m.{ext}"
    mug.to_trimesh().export(p)
    obj = io.load_mesh(p)
    assert io.is_closed_volume(obj.vertices, obj.faces)
    assert obj.volume == pytest.approx(mug.volume, rel=1e-4)
    assert np.allclose(obj.vertices.min(0), mug.vertices.min(0), atol=1e-6)
    assert obj.split == "user" and obj.id == "m" and obj.source == str(p)


def test_gltf_scene_transforms_applied(tmp_path):
    s = trimesh.Scene()
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    s.add_geometry(box, transform=T)
    p = tmp_path / "scene.glb"
    s.export(p)
    obj = io.load_mesh(p)
    assert np.allclose(obj.vertices.mean(0), (1.0, 2.0, 3.0), atol=1e-6)


def test_units_centre_scale(tmp_path, mug):
    p = tmp_path / "mm.ply"
    m = mug.to_trimesh()
    m.apply_scale(1000.0)
    m.apply_translation((5.0, -3.0, 100.0))
    m.export(p)
    a = io.load_mesh(p, units="mm", center="bbox")
    assert np.allclose(a.extents, mug.extents, atol=1e-6)
    assert np.allclose(a.vertices.min(0) + a.vertices.max(0), 0.0, atol=1e-7)
    b = io.load_mesh(p, units="mm", center="ground", scale_to=0.2)
    assert b.extents.max() == pytest.approx(0.2)
    assert b.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    c = io.load_mesh(p, units="mm", center="centroid")
    assert np.allclose(trimesh.Trimesh(c.vertices, c.faces).center_mass, 0.0, atol=1e-6)


def test_repairs(tmp_path, mug):
    m = mug.to_trimesh()
    # flipped faces -> inverted back
    trimesh.Trimesh(m.vertices, m.faces[:, ::-1]).export(tmp_path / "flip.ply")
    a = io.load_mesh(tmp_path / "flip.ply")
    assert a.volume == pytest.approx(mug.volume, rel=1e-4) and any("invert" in s for s in a.params["repair"])
    # a big hole -> rebuilt from the winding number; volume close to the original
    trimesh.Trimesh(m.vertices, m.faces[60:], process=False).export(tmp_path / "open.obj")
    b = io.load_mesh(tmp_path / "open.obj", remesh_res=80)
    assert io.is_closed_volume(b.vertices, b.faces)
    assert any("winding" in s for s in b.params["repair"])
    assert b.volume == pytest.approx(mug.volume, rel=0.05)
    # SDF sign right after repair: points 1.2 mm inside the (>= 3 mm) wall are inside
    pts, fi = trimesh.sample.sample_surface_even(m, 300, seed=0)
    inner = pts - 0.0012 * m.face_normals[fi]
    assert trimesh.Trimesh(b.vertices, b.faces).contains(inner).mean() > 0.95
    # overlapping closed parts -> boolean union (volume of the union, not the sum)
    x = trimesh.creation.box((0.1, 0.1, 0.1))
    y = trimesh.creation.box((0.1, 0.1, 0.1))
    y.apply_translation((0.05, 0.05, 0.0))
    trimesh.util.concatenate([x, y]).export(tmp_path / "two.stl")
    c = io.load_mesh(tmp_path / "two.stl")
    assert c.volume == pytest.approx(0.00175, rel=1e-4) and trimesh.Trimesh(c.vertices, c.faces).body_count == 1
    # remesh="never" refuses an open mesh
    with pytest.raises(InputError, match="open.obj: not a closed surface"):
        io.load_mesh(tmp_path / "open.obj", remesh="never")


BAD = {
    "empty.obj": (b"", "empty file"),
    "junk.ply": (b"hello world\n", "cannot read as PLY"),
    "nan.obj": (b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n", "NaN"),
    "points.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "not a triangle mesh"),
    "plane.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "encloses no volume"),
    "bad.txt": (b"abc", "unsupported mesh format"),
    "badidx.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", ""),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_files_clear_error(tmp_path, name):
    content, msg = BAD[name]
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        io.load_mesh(p)
    assert str(p) in str(e.value) and msg in str(e.value)


def test_missing_file_and_point_cloud(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        io.load_mesh(tmp_path / "nope.ply")
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(tmp_path / "pc.ply")
    with pytest.raises(InputError, match="pc.ply: not a triangle mesh"):
        io.load_mesh(tmp_path / "pc.ply")
    np.savez(tmp_path / "wrong.npz", verts=np.zeros((3, 3)))
    with pytest.raises(InputError, match="needs arrays 'vertices' and 'faces'"):
        io.load_mesh(tmp_path / "wrong.npz")


def test_save_formats_and_cli_nothing_written_on_failure(tmp_path, capsys):
    obj = sample_object("can", 2)
    paths = io.save_object(obj, tmp_path / "can")
    with np.load(paths["npz"]) as z:
        assert z["vertices"].dtype == np.float32 and z["faces"].dtype == np.int32
        assert np.array_equal(z["faces"], obj.faces)
    back = trimesh.load(paths["ply"], process=False)
    assert np.allclose(back.vertices, obj.vertices, atol=1e-6) and np.array_equal(back.faces, obj.faces)
    assert sorted(os.listdir(tmp_path)) == ["can.npz", "can.ply"]  # no temporary files left
    # CLI on a bad file: exit 2, one error line naming the file, nothing written
    bad = tmp_path / "in" / "junk.stl"
    bad.parent.mkdir()
    bad.write_bytes(b"\x00" * 10)
    out = tmp_path / "out"
    rc = main(["objects", "repair", str(bad), "--out", str(out / "x.ply")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and "junk.stl" in err
    assert not out.exists()


def test_cli_sample_and_repair(tmp_path, capsys):
    import json

    out = tmp_path / "objs"
    assert main(["objects", "sample", "--category", "bottle,knife", "--n", "2", "--seed", "4", "--out", str(out)]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert [o["category"] for o in man["objects"]] == ["bottle", "bottle", "knife", "knife"]
    for o in man["objects"]:
        assert (out / o["ply"]).exists() and (out / o["npz"]).exists()
    # same seed, --n 1 is a prefix of --n 2
    out2 = tmp_path / "objs2"
    assert main(["objects", "sample", "--category", "bottle", "--n", "1", "--seed", "4", "--out", str(out2)]) == 0
    man2 = json.loads((out2 / "manifest.json").read_text())
    assert man2["objects"][0]["id"] == man["objects"][0]["id"]
    assert main(["objects", "sample", "--category", "teapot", "--out", str(tmp_path / "t")]) == 2
    assert "unknown category 'teapot'" in capsys.readouterr().err
    src = out / man["objects"][0]["ply"]
    assert main(["objects", "repair", str(src), "--out", str(tmp_path / "r.npz"), "--center", "bbox",
                 "--scale-to", "0.1"]) == 0
    with np.load(tmp_path / "r.npz") as z:
        assert np.ptp(z["vertices"], axis=0).max() == pytest.approx(0.1, rel=1e-5)
