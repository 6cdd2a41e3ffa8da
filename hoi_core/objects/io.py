"""User meshes: load (OBJ, PLY, STL, OFF, GLB/glTF), validate, repair to a watertight surface,
normalise, and save in the project's formats (``.npz`` per the SceneSpec mesh contract, ``.ply``).

Why repair matters: every SDF in the project (grasp penetration, TSDF grids) decides inside from
outside with the mesh, so an open or inconsistently wound mesh gives wrong signs. :func:`repair`
first tries cheap fixes (merge duplicate vertices, drop degenerate/duplicate faces, fill small holes,
make the winding consistent and outward). If the mesh is still not a closed, consistently oriented
surface, it is rebuilt: the generalised winding number of the triangle soup (libigl's fast winding
number, robust to holes, overlaps and flipped faces) is evaluated on a voxel grid and the 0.5 level
set is extracted with marching cubes on a grid offset from the bounding box (:data:`GRID_OFFSET`:
an aligned grid puts nodes exactly on axis-aligned faces, where that surface tears). If that surface
is still not a closed 2-manifold, a more robust route rebuilds it from the smoothed occupancy of the
same field (:func:`voxel_remesh`); :func:`rebuild_closed` tries the routes in turn and raises an
InputError naming each failure when none works.

Errors are :class:`hoi_core.errors.InputError` naming the file; nothing is written on failure (the
save functions write a temporary file in the target folder and move it into place: :mod:`hoi_core.atomic`).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hoi_core import atomic
from hoi_core.errors import InputError
from hoi_core.objects import ObjectMesh

SUPPORTED = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: The longest side (metres) of an object a hand can grasp: ``hoi grasp`` and the planner refuse
#: objects outside it (a mesh in the wrong unit is the usual cause).
GRASPABLE_SIZE_M = (0.01, 1.0)


def graspable_size_error(longest_m: float, what: str, hint: str = "wrong --units? use --scale-to") -> str | None:
    """The error message for an object whose longest side ``longest_m`` lies outside
    :data:`GRASPABLE_SIZE_M`, or None when it lies inside."""
    lo, hi = GRASPABLE_SIZE_M
    if lo <= longest_m <= hi:
        return None
    return (f"{what}: object is {longest_m:.3g} m long; a hand grasps objects of {lo * 100:g} cm to {hi:g} m "
            f"({hint})")


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------
def read_arrays(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N,3) float64 and faces (F,3) int64 of the triangle mesh in ``path``.

    A glTF/GLB scene is flattened with its node transforms. Raises InputError naming the file if it
    is missing, unreadable, not a triangle mesh (e.g. a point cloud), empty, or has NaN/inf values.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if not p.is_file():
        raise InputError(f"{p}: not a file")
    ext = p.suffix.lower()
    if ext == ".npz":
        return _read_npz(p)
    if ext not in SUPPORTED:
        raise InputError(f"{p}: unsupported mesh format {ext!r} (use one of {', '.join(SUPPORTED + ('.npz',))})")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: empty file")
    import trimesh

    try:
        loaded = trimesh.load(str(p), process=False)
    except Exception as e:  # trimesh raises many types for corrupt files; report them all
        raise InputError(f"{p}: cannot read as {ext[1:].upper()}: {type(e).__name__}: {e}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = []
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            g = loaded.geometry[gname]
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                meshes.append((trimesh.transformations.transform_points(g.vertices, T), g.faces))
        if not meshes:
            kinds = sorted({type(g).__name__ for g in loaded.geometry.values()}) or ["nothing"]
            raise InputError(f"{p}: contains no triangle mesh (found {', '.join(kinds)})")
        vs, fs, off = [], [], 0
        for v, f in meshes:
            vs.append(v)
            fs.append(np.asarray(f) + off)
            off += len(v)
        v, f = np.concatenate(vs), np.concatenate(fs)
    elif isinstance(loaded, trimesh.Trimesh):
        v, f = np.asarray(loaded.vertices), np.asarray(loaded.faces)
    else:
        raise InputError(f"{p}: not a triangle mesh (got a {type(loaded).__name__}, e.g. a point cloud or a curve)")
    return validate_arrays(v, f, str(p))


def _read_npz(p: Path):
    try:
        with np.load(p, allow_pickle=False) as z:
            if "vertices" not in z or "faces" not in z:
                raise InputError(f"{p}: npz mesh needs arrays 'vertices' and 'faces' (has {', '.join(z.files) or 'none'})")
            v, f = z["vertices"], z["faces"]
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{p}: cannot read as npz: {type(e).__name__}: {e}") from None
    return validate_arrays(v, f, str(p))


def validate_arrays(v, f, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Check shapes, finiteness and index ranges; return float64 vertices and int64 faces."""
    v = np.asarray(v)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"{name}: vertices must have shape (N, 3), got {v.shape}")
    if len(v) == 0 or f.size == 0:
        raise InputError(f"{name}: empty mesh ({len(v)} vertices, {0 if f.ndim < 1 else len(f)} faces)")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{name}: faces must be triangles with shape (F, 3), got {f.shape}")
    if not np.issubdtype(v.dtype, np.number) or not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"{name}: vertices must be numbers and faces integers (got {v.dtype}, {f.dtype})")
    v = v.astype(np.float64)
    bad = ~np.isfinite(v).all(1)
    if bad.any():
        raise InputError(f"{name}: {int(bad.sum())} vertices have NaN or infinite coordinates")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{name}: face indices out of range [0, {len(v)})")
    ext = v.max(0) - v.min(0)
    if not (ext > 0).sum() >= 2:
        raise InputError(f"{name}: degenerate mesh (extent {ext.tolist()})")
    return v, f


# ----------------------------------------------------------------------------------------------
# repair
# ----------------------------------------------------------------------------------------------
def is_closed_volume(v: np.ndarray, f: np.ndarray) -> bool:
    """Watertight, consistently wound and with positive volume."""
    import trimesh

    m = trimesh.Trimesh(v, f, process=False)
    return bool(m.is_watertight and m.is_winding_consistent and m.volume > 0)


def repair(v: np.ndarray, f: np.ndarray, *, remesh: str = "auto", res: int = 96,
           name: str = "mesh") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Make (v, f) a closed, outward-oriented surface. Returns (v, f, steps done).

    remesh: "auto" rebuilds through the winding-number field only when the cheap fixes fail,
    "always" always rebuilds, "never" raises InputError if the cheap fixes are not enough.
    """
    import trimesh

    if remesh not in ("auto", "always", "never"):
        raise InputError(f"remesh must be auto, always or never, not {remesh!r}")
    steps: list[str] = []
    m = trimesh.Trimesh(v, f, process=False)
    n0v, n0f = len(m.vertices), len(m.faces)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if (len(m.vertices), len(m.faces)) != (n0v, n0f):
        steps.append(f"cleaned ({n0v}->{len(m.vertices)} vertices, {n0f}->{len(m.faces)} faces)")
    if len(m.faces) == 0:
        raise InputError(f"{name}: no non-degenerate faces")
    if remesh != "always":
        if not m.is_watertight:
            trimesh.repair.fill_holes(m)
            if m.is_watertight:
                steps.append("filled holes")
        if m.is_watertight:
            if not m.is_winding_consistent:
                trimesh.repair.fix_winding(m)
                steps.append("fixed winding")
            if m.volume < 0:
                m.invert()
                steps.append("inverted (faces pointed inward)")
        if is_closed_volume(m.vertices, m.faces):
            merged = _union_parts(m)
            if merged is None:
                return np.asarray(m.vertices), np.asarray(m.faces, np.int64), steps
            if not isinstance(merged, str):
                steps.append(f"merged {m.body_count} overlapping closed parts (boolean union)")
                return merged[0], merged[1], steps
        if remesh == "never":
            raise InputError(f"{name}: not a closed surface after simple repairs "
                             f"(watertight={m.is_watertight}); allow remeshing to fix it")
    v2, f2, how = rebuild_closed(np.asarray(m.vertices), np.asarray(m.faces), res=res, name=name)
    steps.append(how)
    return v2, f2, steps


def rebuild_closed(v: np.ndarray, f: np.ndarray, res: int = 96, name: str = "mesh"):
    """Rebuild a closed surface from a triangle soup, trying the routes in turn. Returns
    (vertices, faces, a sentence saying which route made it).

    1. :func:`winding_number_remesh` at ``res`` (marching cubes of the winding-number field);
    2. if its surface is not a closed 2-manifold, :func:`voxel_remesh` at ``res`` and then at
       1.5 x ``res`` (marching cubes of the smoothed occupancy, specks removed).

    Raises InputError naming every route's failure when none gives a closed surface (the planner
    then skips the mesh for another source and counts it, see docs/jobs.md)."""
    errors = []
    try:
        v2, f2 = winding_number_remesh(v, f, res=res, name=name)
        return v2, f2, f"rebuilt from the winding-number field at {res} voxels along the longest side"
    except InputError as e:
        if "encloses no volume" in str(e):
            raise
        errors.append(f"winding-number field at {res}: {_reason(e, name)}")
    for r in (res, int(round(1.5 * res))):
        try:
            v2, f2 = voxel_remesh(v, f, res=r, name=name)
            return v2, f2, (f"rebuilt from the smoothed winding-number occupancy at {r} voxels along the "
                            f"longest side (the winding-number surface was not closed)")
        except InputError as e:
            errors.append(f"smoothed occupancy at {r}: {_reason(e, name)}")
    raise InputError(f"{name}: cannot repair: no route gives a closed surface ({'; '.join(errors)})")


def _reason(e: Exception, name: str) -> str:
    msg = str(e)
    return msg[len(name) + 2:] if msg.startswith(f"{name}: ") else msg


def _union_parts(m):
    """Union the closed parts of ``m`` with manifold3d if they overlap.

    Several disjoint closed parts are fine. Overlapping parts give the right inside/outside sign
    but wrong distances near their internal faces, so they are merged into one surface.
    Returns (vertices, faces) of the union, or None when there is nothing to merge or the parts
    are not valid manifolds (then the caller rebuilds the surface).
    """
    import manifold3d as m3d

    if m.body_count <= 1:
        return None
    bodies = m.split(only_watertight=False)
    if any(b.volume <= 0 for b in bodies):
        return None  # an inward-facing part is a cavity (a hollow shell): valid as it is
    parts = []
    for b in bodies:
        mm = m3d.Manifold(m3d.Mesh(np.asarray(b.vertices, np.float32), np.asarray(b.faces, np.uint32)))
        if mm.status() != m3d.Error.NoError or mm.is_empty():
            return "invalid"
        parts.append(mm)
    total = sum(p.volume() for p in parts)
    union = m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)
    if union.volume() > total * (1 - 1e-6):
        return None
    out = union.to_mesh()
    return np.asarray(out.vert_properties[:, :3], np.float64), np.asarray(out.tri_verts, np.int64)


def winding_number_field(v: np.ndarray, f: np.ndarray, lo: np.ndarray, pitch: float, dims, block: int = 4):
    """|generalised winding number| of (v, f) on the voxel grid ``lo + pitch * index`` (dims).

    Coarse to fine: the field is evaluated at the centre of every block of ``block``³ voxels;
    blocks close to the surface or whose value is near the 0.5 level (a hole spanned by the level
    set) are evaluated voxel by voxel, the others take 0 or 1 from their centre. Far from the
    surface the field is smooth and away from 0.5, so only a thin band needs the fine evaluation.
    """
    import igl

    v = np.ascontiguousarray(v, np.float64)
    f = np.ascontiguousarray(f, np.int64)
    dims = np.asarray(dims)
    nb = dims // block
    cidx = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3)
    centres = lo + pitch * (cidx * block + (block - 1) / 2.0)
    wc = np.abs(igl.fast_winding_number(v, f, centres))
    d2 = igl.point_mesh_squared_distance(centres, v, f)[0]
    half_diag = 0.5 * np.sqrt(3) * block * pitch
    refine = (np.sqrt(d2) < half_diag + 1.5 * pitch) | (np.abs(wc - 0.5) < 0.35)
    w = np.repeat(np.repeat(np.repeat((wc > 0.5).astype(np.float32).reshape(nb), block, 0), block, 1), block, 2)
    local = np.stack(np.meshgrid(*[np.arange(block)] * 3, indexing="ij"), -1).reshape(-1, 3)
    ref = cidx[refine]
    if len(ref):
        vox = (ref[:, None, :] * block + local[None]).reshape(-1, 3)
        wf = np.abs(igl.fast_winding_number(v, f, lo + pitch * vox.astype(np.float64)))
        w[vox[:, 0], vox[:, 1], vox[:, 2]] = wf
    return w, float(refine.mean())


#: Offset of the remeshing grid from the bounding box, in voxels. A grid aligned with the bounding
#: box puts its nodes exactly on every axis-aligned face at a side of the box (a box, a LEGO brick,
#: any CAD part): there the winding number is 0.5 to rounding, marching cubes puts vertices on the
#: nodes, and the surface comes out with collapsed triangles and edges shared by four faces — the
#: "remeshed surface is still not watertight" failure of the first version (tests/objects).
GRID_OFFSET = 0.371


def _remesh_grid(v: np.ndarray, res: int, block: int, offset: float):
    lo, hi = v.min(0), v.max(0)
    pitch = float((hi - lo).max()) / res
    pad = 2 * block
    lo = lo - (pad + offset) * pitch
    dims = np.ceil((hi - lo + pad * pitch) / pitch).astype(int) + 1
    dims = ((dims + block - 1) // block) * block
    return lo, pitch, dims


def _level_surface(field: np.ndarray, lo: np.ndarray, pitch: float, level: float = 0.5):
    """Marching cubes of ``field`` at ``level``: values within 1e-6 of the level are moved just
    below it (a vertex exactly on a node gives zero-length edges), degenerate triangles dropped."""
    import trimesh
    from skimage.measure import marching_cubes

    w = np.array(field, np.float64)
    near = np.abs(w - level) < 1e-6
    w[near] = level - 1e-6
    verts, faces, _, _ = marching_cubes(w, level=level, spacing=(pitch,) * 3, allow_degenerate=False)
    m = trimesh.Trimesh(verts + lo, faces.astype(np.int64), process=False)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.remove_unreferenced_vertices()
    return m


def _is_closed_manifold(m) -> bool:
    """Watertight, consistently wound, positive volume, and a valid manifold3d solid (no edge or
    vertex shared by two sheets)."""
    import manifold3d as m3d

    if not (len(m.faces) and m.is_watertight and m.is_winding_consistent):
        return False
    mm = m3d.Manifold(m3d.Mesh(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)))
    return mm.status() == m3d.Error.NoError and not mm.is_empty()


def _finish(m, max_faces: int):
    """Decimate to at most ``max_faces`` (libigl edge collapse, kept only if still closed) and
    orient outward."""
    import trimesh

    if len(m.faces) > max_faces:
        import igl

        V, F, _, _ = igl.decimate(np.asfortranarray(m.vertices, np.float64),
                                  np.asfortranarray(m.faces, np.int32), int(max_faces))
        d = trimesh.Trimesh(np.asarray(V), np.asarray(F), process=True)
        if d.is_watertight and d.is_winding_consistent and abs(d.volume) > 0.9 * abs(m.volume):
            m = d
    if m.volume < 0:
        m.invert()
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def winding_number_remesh(v: np.ndarray, f: np.ndarray, res: int = 128, name: str = "mesh",
                          max_faces: int = 20000, offset: float = GRID_OFFSET):
    """Closed surface at generalised winding number 0.5 on a voxel grid (marching cubes),
    decimated to at most ``max_faces`` faces (libigl edge collapse) when it stays watertight.

    offset: the grid's offset from the bounding box in voxels (:data:`GRID_OFFSET`; 0 is the
    first version's grid, kept to reproduce its failure in tests)."""
    block = 4
    lo, pitch, dims = _remesh_grid(v, res, block, offset)
    w, _frac = winding_number_field(v, f, lo, pitch, dims, block)
    if w.max() < 0.5:
        raise InputError(f"{name}: cannot repair: the surface encloses no volume (winding number < 0.5 everywhere); "
                         "it may be a single sheet or plane")
    m = _level_surface(w, lo, pitch)
    if not _is_closed_manifold(m):
        raise InputError(f"{name}: remeshed surface is still not watertight")
    return _finish(m, max_faces)


def voxel_remesh(v: np.ndarray, f: np.ndarray, res: int = 96, name: str = "mesh", max_faces: int = 20000,
                 smooth: float = 0.7, min_part: float = 0.01, offset: float = 0.613):
    """The robust route: a closed surface from the *occupancy* of the winding-number field.

    The voxels with winding number > 0.5 are the solid; connected parts holding less than
    ``min_part`` of the solid volume are dropped (an open sheet or a flipped patch leaves specks
    where its winding number is 0.5 on both sides); the occupancy is smoothed by a Gaussian of
    ``smooth`` voxels and cut at 0.5 by marching cubes. A smooth field with empty borders gives a
    closed 2-manifold (checked with manifold3d); features thinner than about a voxel are lost."""
    from scipy import ndimage

    block = 4
    lo, pitch, dims = _remesh_grid(v, res, block, offset)
    w, _frac = winding_number_field(v, f, lo, pitch, dims, block)
    occ = w > 0.5
    if not occ.any():
        raise InputError(f"{name}: cannot repair: the surface encloses no volume (winding number < 0.5 everywhere); "
                         "it may be a single sheet or plane")
    lab, n = ndimage.label(occ)
    if n > 1:
        sizes = np.bincount(lab.ravel())[1:]
        keep = np.nonzero(sizes >= max(min_part * sizes.sum(), 1))[0] + 1
        occ = np.isin(lab, keep)
    field = ndimage.gaussian_filter(occ.astype(np.float32), smooth)
    if field.max() < 0.5:
        raise InputError(f"{name}: the solid is thinner than the voxels at {res} along the longest side")
    m = _level_surface(field, lo, pitch)
    if not _is_closed_manifold(m):
        raise InputError(f"{name}: smoothed occupancy surface is not a closed manifold")
    return _finish(m, max_faces)


# ----------------------------------------------------------------------------------------------
# normalisation and the public loader
# ----------------------------------------------------------------------------------------------
def normalise(v: np.ndarray, *, center: str | None = None, scale_to: float | None = None,
              faces: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Centre and/or scale vertices. Returns (vertices, {"scale": s, "offset": t}) with v' = s*v + t.

    center: None (keep), "bbox" (bounding-box centre at the origin), "centroid" (volume centroid at
    the origin), "ground" (rest on z = 0 with the x-y bounding box centred, like procedural objects).
    scale_to: the longest bounding-box side in metres after scaling.
    """
    s = 1.0
    if scale_to is not None:
        if not (scale_to > 0 and np.isfinite(scale_to)):
            raise InputError(f"scale_to must be a positive size in metres, got {scale_to}")
        s = float(scale_to) / float((v.max(0) - v.min(0)).max())
    v = v * s
    t = np.zeros(3)
    if center in (None, "none"):
        pass
    elif center == "bbox":
        t = -(v.max(0) + v.min(0)) / 2
    elif center == "centroid":
        t = -_centroid(v, faces)
    elif center == "ground":
        lo, hi = v.min(0), v.max(0)
        t = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    else:
        raise InputError(f"center must be none, bbox, centroid or ground, not {center!r}")
    return v + t, {"scale": s, "offset": t.tolist()}


def _centroid(v, faces):
    if faces is None:
        return v.mean(0)
    import trimesh

    m = trimesh.Trimesh(v, faces, process=False)
    return np.asarray(m.center_mass) if m.is_watertight and m.volume > 0 else v.mean(0)


def load_mesh(path: str | os.PathLike, *, units: str = "m", center: str | None = None,
              scale_to: float | None = None, repair_mesh: bool = True, remesh: str = "auto",
              remesh_res: int = 96, category: str = "user", id: str | None = None) -> ObjectMesh:
    """Load a user mesh as an :class:`ObjectMesh` (metres), repaired to a closed surface.

    units: the file's length unit (m, cm, mm, in), converted to metres first. Then ``center`` and
    ``scale_to`` as in :func:`normalise`. ``params`` records what was done (``repair`` steps,
    ``scale``, ``offset``).
    """
    if units not in UNITS:
        raise InputError(f"units must be one of {', '.join(UNITS)}, not {units!r}")
    name = str(path)
    v, f = read_arrays(path)
    v = v * UNITS[units]
    steps: list[str] = []
    if repair_mesh:
        v, f, steps = repair(v, f, remesh=remesh, res=remesh_res, name=name)
    elif not is_closed_volume(v, f):
        raise InputError(f"{name}: not a closed, outward-oriented surface (repair was turned off)")
    v, info = normalise(v, center=center, scale_to=scale_to, faces=f)
    oid = id if id is not None else Path(path).stem
    params = {"units": units, "repair": steps, **info}
    return ObjectMesh(v, f, category, oid, params=params, source=str(path), split="user")


# ----------------------------------------------------------------------------------------------
# writing (atomic)
# ----------------------------------------------------------------------------------------------
def save_npz(vertices: np.ndarray, faces: np.ndarray, path, uv: np.ndarray | None = None) -> None:
    """Mesh .npz per the SceneSpec contract: ``vertices`` (N,3) float32, ``faces`` (F,3) int32."""
    arrays = {"vertices": np.asarray(vertices, np.float32), "faces": np.asarray(faces, np.int32)}
    if uv is not None:
        arrays["uv"] = np.asarray(uv, np.float32)

    with atomic.open_write(path, "wb", fsync=False) as fh:
        np.savez_compressed(fh, **arrays)


def save_ply(vertices: np.ndarray, faces: np.ndarray, path) -> None:
    """Binary little-endian PLY (float32 x, y, z; uint8 count + int32 indices)."""
    v = np.asarray(vertices, "<f4")
    f = np.asarray(faces, "<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment HOI Toolkit, metres\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    frec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    frec["n"] = 3
    frec["i"] = f

    atomic.write_bytes(path, header + v.tobytes() + frec.tobytes(), fsync=False)


def save_json(data, path) -> None:
    """JSON file written atomically (indent 1, no final newline)."""
    atomic.write_json(path, data, indent=1, newline=False, fsync=False)


def save_object(obj: ObjectMesh, stem) -> dict[str, str]:
    """Write ``<stem>.ply`` and ``<stem>.npz``; returns their paths."""
    stem = Path(stem)
    save_ply(obj.vertices, obj.faces, stem.with_suffix(".ply"))
    save_npz(obj.vertices, obj.faces, stem.with_suffix(".npz"))
    return {"ply": str(stem.with_suffix(".ply")), "npz": str(stem.with_suffix(".npz"))}
