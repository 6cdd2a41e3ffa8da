"""A result's hand and object as a glTF 2.0 binary (``hoi result export``), written with trimesh.

Each part is one mesh node named ``hand``/``object`` with a metallic-roughness PBR material: its baked
texture as ``baseColorTexture`` when the result has one (the UVs go out as TEXCOORD_0; glTF's
origin is the image's top-left, trimesh flips v on the way out and back in), else the part's material
colour as ``baseColorFactor`` (linear RGB, as glTF wants it). Coordinates are the world frame (or
the hand frame), metres, turned from the toolkit's +Z-up into glTF's +Y-up (x, y, z) -> (x, z, -y),
which Blender's glTF importer turns back, so the parts land where ``hoi`` put them.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from hoi_core import atomic
from hoi_core.errors import InputError

#: toolkit (+Z up) -> glTF (+Y up)
Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
DEFAULT_COLOR = {"hand": (0.8, 0.55, 0.45), "object": (0.6, 0.6, 0.6)}   # linear RGB, no material


def scene_of(result, frame: str = "world"):
    """A :class:`trimesh.Scene` of the result's parts."""
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    if frame not in ("world", "hand"):
        raise InputError(f"--frame {frame!r}: choose world or hand")
    scene = trimesh.Scene()
    for part in ("hand", "object"):
        m = result.mesh_w(part) if frame == "world" else getattr(result, part)
        if m is None:
            continue
        mat = getattr(result, f"{part}_material") or {}
        tex = getattr(result, f"{part}_texture")
        kw = dict(name=part, metallicFactor=float(mat.get("metallic", 0.0)),
                  roughnessFactor=float(mat.get("roughness", 0.6)), doubleSided=False)
        if tex is not None:
            img = Image.fromarray(tex) if isinstance(tex, np.ndarray) else Image.open(tex).convert("RGB")
            visual = TextureVisuals(uv=m.uv.astype(np.float64), material=PBRMaterial(baseColorTexture=img, **kw))
        else:
            c = list(mat.get("base_color", DEFAULT_COLOR[part])) + [1.0]
            visual = TextureVisuals(material=PBRMaterial(baseColorFactor=c, **kw))
        tm = trimesh.Trimesh(m.vertices.astype(np.float64) @ Y_UP.T, m.faces, visual=visual, process=False)
        scene.add_geometry(tm, node_name=part, geom_name=part)
    if not scene.geometry:
        raise InputError("the result has neither a hand nor an object to export")
    return scene


def write_glb(result, path, frame: str = "world") -> int:
    """Write ``result`` as a ``.glb`` at ``path`` (atomically); returns the number of meshes."""
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise InputError(f"--out {path}: the glTF binary export needs a .glb file name")
    scene = scene_of(result, frame)
    data = scene.export(file_type="glb")
    atomic.write_bytes(path, data)
    return len(scene.geometry)


def read_glb(path):
    """``{node name: trimesh.Trimesh}`` of a .glb, vertices back in the toolkit's +Z-up frame."""
    import trimesh

    with open(path, "rb") as fh:
        scene = trimesh.load(io.BytesIO(fh.read()), file_type="glb", force="scene", process=False)
    out = {}
    for node in scene.graph.nodes_geometry:
        T, g = scene.graph[node]
        m = scene.geometry[g].copy()
        m.apply_transform(T)
        m.vertices = np.asarray(m.vertices) @ Y_UP   # inverse of Y_UP (orthogonal)
        out[node] = m
    return out
