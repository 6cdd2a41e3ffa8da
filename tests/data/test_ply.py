"""hoi_core.data.ply, the project's one PLY reader (hoi_core.data.reader and hoi_core.result use it)."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core import result as R
from hoi_core.data import ply, reader
from hoi_core.errors import InputError
from render_jobs import writer


def _mesh(n=40, f=30, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)).astype(np.float32), rng.integers(0, n, (f, 3))


def test_reads_what_the_renderer_writes(tmp_path):
    v, f = _mesh()
    writer.write_ply(str(tmp_path / "m.ply"), v, f)
    m = ply.read_ply(tmp_path / "m.ply")
    assert np.array_equal(m.vertices, v) and np.array_equal(m.faces, f) and m.colors is None
    assert m.trailing == ""
    with open(tmp_path / "m.ply", "ab") as fh:                 # data after the last element: kept apart
        fh.write(b"\0" * 10)
    assert ply.read_ply(tmp_path / "m.ply").trailing == "10 bytes"
    writer.write_ply(str(tmp_path / "m.ply"), v, f)
    rv, rf = reader.read_ply(tmp_path / "m.ply")               # the dataset reader ...
    rm = R.read_ply(tmp_path / "m.ply")                        # ... and the Result one agree
    assert rv.dtype == np.float32 and np.array_equal(rv, v) and np.array_equal(rf, f)
    assert np.array_equal(rm.vertices, v) and np.array_equal(rm.faces, f)


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_reads_trimesh_exports(tmp_path, encoding):
    trimesh = pytest.importorskip("trimesh")
    t = trimesh.creation.icosphere(2)
    t.export(tmp_path / "s.ply", encoding=encoding)
    m = ply.read_ply(tmp_path / "s.ply")
    np.testing.assert_allclose(m.vertices, t.vertices, atol=1e-6)
    assert np.array_equal(m.faces, t.faces)


def test_polygons_big_endian_and_ascii_are_fan_triangulated(tmp_path):
    head = ("ply\nformat {} 1.0\nelement vertex 5\nproperty double x\nproperty double y\nproperty double z\n"
            "element face 2\nproperty list uchar uint vertex_indices\nend_header\n")
    body = (np.arange(15, dtype=">f8").tobytes() + bytes([4]) + np.array([0, 1, 2, 3], ">u4").tobytes()
            + bytes([3]) + np.array([0, 1, 4], ">u4").tobytes())
    (tmp_path / "b.ply").write_bytes(head.format("binary_big_endian").encode() + body)
    (tmp_path / "a.ply").write_text(head.format("ascii") + "0 1 2\n3 4 5\n6 7 8\n9 10 11\n12 13 14\n"
                                    "4 0 1 2 3\n3 0 1 4\n")
    for name in ("a.ply", "b.ply"):
        m = ply.read_ply(tmp_path / name)
        assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]
        assert m.vertices[4].tolist() == [12, 13, 14]


def _corrupt(src: bytes, how: str) -> bytes:
    if how == "truncated":
        return src[: len(src) // 2]
    if how == "float128":
        return src.replace(b"property float x", b"property float128 x")
    if how == "count-abc":
        return src.replace(b"element vertex 40", b"element vertex abc")
    if how == "huge-count":
        return src.replace(b"element vertex 40", b"element vertex 99999999999999")
    if how == "no-end-header":
        return src[:60]
    if how == "not-ply":
        return b"\x89PNG\r\n" + src
    if how == "float-list":
        return src.replace(b"list uchar int", b"list uchar float")
    raise AssertionError(how)


@pytest.mark.parametrize("how,message", [
    ("truncated", "truncated: the file ends inside element 'vertex'"),
    ("float128", "unknown property type 'float128'"),
    ("count-abc", "element vertex count 'abc' is not a non-negative integer"),
    ("huge-count", "truncated"),
    ("no-end-header", "no end_header"),
    ("not-ply", "not a PLY file"),
    ("float-list", "must be integers"),
])
def test_malformed_files_are_named_errors(tmp_path, how, message):
    """Field report item 10: `property float128 x` was a KeyError, `element vertex abc` a bare
    ValueError from int(), a truncated body numpy's "buffer is smaller than requested size"."""
    v, f = _mesh()
    writer.write_ply(str(tmp_path / "ok.ply"), v, f)
    p = tmp_path / "bad.ply"
    p.write_bytes(_corrupt((tmp_path / "ok.ply").read_bytes(), how))
    with pytest.raises(ply.PlyError, match=message) as e:
        ply.read_ply(p)
    assert str(e.value).startswith(f"{p}: ") and isinstance(e.value, InputError)
    with pytest.raises(R.ResultError, match="bad.ply"):      # result.read_ply: the same reader
        R.read_ply(p)
    with pytest.raises(InputError, match="bad.ply"):          # data.reader.read_ply too
        reader.read_ply(p)


def test_mesh_issues(tmp_path):
    v, f = _mesh()
    vn = v.copy()
    vn[3] = np.nan
    fb = f.copy()
    fb[0, 0] = 99
    cases = {"nan": (vn, f), "bad-faces": (v, fb), "empty-mesh": (np.zeros((0, 3), np.float32), np.zeros((0, 3)))}
    for code, (vv, ff) in cases.items():
        writer.write_ply(str(tmp_path / f"{code}.ply"), vv, ff)
        m = ply.read_ply(tmp_path / f"{code}.ply", check=False)
        assert [c for c, _ in ply.mesh_issues(m.vertices, m.faces)] == [code]
        with pytest.raises(ply.PlyError, match=f"{code}.ply"):
            ply.read_ply(tmp_path / f"{code}.ply")
    with pytest.raises(ply.PlyError, match="missing"):
        ply.read_ply(tmp_path / "nope.ply")
