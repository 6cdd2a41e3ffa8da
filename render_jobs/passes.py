"""One Cycles render per view, every pass from that render, read back from a multilayer EXR.

Cycles writes Depth (planar camera z, metres, background 1e10) and Object Index (exact integers,
the objects' ``pass_index``) from the first sample of each pixel, and accumulates Normal (world
space) over all samples, so silhouette normals are shorter than 1 (renormalised in writer.py).
Blender 5.0 writes the multilayer EXR as one part per pass; exr.read_channels reads all parts.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from render_jobs import compat, exr

BACKGROUND_DEPTH_CYCLES = 1e10  # what Cycles writes where no surface was hit


@dataclass
class ViewPasses:
    rgb_linear: np.ndarray            # (H, W, 3) float32 scene-linear Combined (denoised if enabled)
    depth: np.ndarray | None          # (H, W) float32 camera z in metres; >= 1e9 where nothing was hit
    normal_world: np.ndarray | None   # (H, W, 3) float32 world-space normals (not unit at edges)
    index: np.ndarray | None          # (H, W) uint8 pass_index of the first-sample hit (0: none)


def render_view(scene, cam_obj, camera: dict, exr_path: str, gt_passes: bool = True) -> ViewPasses:
    """Render the scene through ``cam_obj`` (set from the spec ``camera``) into ``exr_path``, read
    every pass back, delete the file and return the arrays."""
    import bpy

    compat.apply_camera(scene, cam_obj, camera["K"], camera["cTw"], camera["width"], camera["height"])
    scene.camera = cam_obj
    if not exr_path.endswith(".exr"):
        raise ValueError(f"render target must end with .exr: {exr_path}")
    scene.render.filepath = exr_path
    scene.render.use_file_extension = False
    bpy.ops.render.render(write_still=True)
    if not os.path.isfile(exr_path):
        raise RuntimeError(f"Cycles wrote no file at {exr_path}")
    ch = exr.read_channels(exr_path)
    os.remove(exr_path)
    names = compat.pass_channels(scene.view_layers[0].name)

    def get(key):
        missing = [n for n in names[key] if n not in ch]
        if missing:
            raise RuntimeError(f"render result lacks channels {missing}; has {sorted(ch)}")
        return [ch[n] for n in names[key]]

    H, W = int(camera["height"]), int(camera["width"])
    rgb = np.stack(get("rgb")[:3], axis=-1).astype(np.float32)
    if rgb.shape[:2] != (H, W):
        raise RuntimeError(f"render is {rgb.shape[1]}x{rgb.shape[0]}, camera says {W}x{H}")
    if not gt_passes:
        return ViewPasses(rgb, None, None, None)
    depth = get("depth")[0].astype(np.float32)
    normal = np.stack(get("normal"), axis=-1).astype(np.float32)
    index = np.rint(get("index")[0]).astype(np.int64)
    if index.min() < 0 or index.max() > 255:
        raise RuntimeError(f"object index out of range: {index.min()}..{index.max()}")
    return ViewPasses(rgb, depth, normal, index.astype(np.uint8))
