"""Batch TSDFs for a rendered dataset (the engine behind ``hoi dataset sdf``).

For each frame folder ``DIR/frames/<id>/`` (dataset layout: docs/dataset-format.md; every folder,
whatever the index says: :func:`hoi_core.data.frames.frame_folders`): ``meshes/hand.ply`` and
``meshes/object.ply`` are in the WORLD frame; ``wTh`` comes from ``annotations.json`` (else
``scene.json``: :func:`hoi_core.data.frames.frame_wTh`). Both meshes are mapped to the hand frame
(``hTw = inverse(wTh)``) and their TSDFs on the hand-frame grid :func:`hoi_core.geometry.grid.hand_grid`
are written to ``sdf_<res>.npz``:

    hand, object   (R,R,R) float32, negative inside, clipped to ±trunc, index [i,j,k] = x,y,z
    grid_res, grid_center (3,), grid_side, trunc, frame ("h")   grid metadata
    version        1

The file is written atomically (:mod:`hoi_core.atomic`: a temporary name in the frame folder, renamed
into place), so a frame either has a complete file or none. Frames that already have the file are skipped. A frame that
fails (missing/broken mesh, bad wTh) is counted and reported, and the run goes on.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hoi_core import atomic
from hoi_core.data import format as fmt
from hoi_core.data.frames import frame_folders, frame_wTh
from hoi_core.data.frames import sdf_name as sdf_filename
from hoi_core.errors import InputError
from hoi_core.geometry.grid import DEFAULT_TRUNC, hand_grid

SDF_VERSION = 1
# the layout's names (hoi_core.data.format), kept here for old imports (hoi_core.geometry.dataset_sdf)
FRAMES = fmt.FRAMES
ANNOTATIONS = fmt.ANNOTATIONS_JSON
HAND_PLY = fmt.HAND_PLY
OBJECT_PLY = fmt.OBJECT_PLY
TEMP_PREFIX = fmt.TEMP_PREFIX


def _load_ply(path: Path):
    """(vertices float64, faces int64) through the project's PLY reader: a malformed, truncated,
    empty or NaN mesh is an InputError naming the file (so the frame is counted as failed)."""
    from hoi_core.data.ply import read_ply

    m = read_ply(path)
    return m.vertices, m.faces


def _read_wTh(path: Path) -> np.ndarray:
    """``wTh`` of the frame whose ``annotations.json`` is ``path`` (the layer's rule,
    :func:`hoi_core.data.frames.frame_wTh`: annotations, else scene.json)."""
    return frame_wTh(Path(path).parent)


def frame_tsdf(frame_dir, res: int = 64, trunc: float | None = None, sign: str = "auto") -> dict:
    """{"hand": (R,R,R), "object": (R,R,R)} float32 TSDFs of one frame in the hand-frame grid."""
    from hoi_core.geometry.sdf import mesh_to_tsdf
    from hoi_core.geometry.transforms import apply, inverse

    frame_dir = Path(frame_dir)
    trunc = DEFAULT_TRUNC if trunc is None else float(trunc)
    grid = hand_grid(res)
    hTw = inverse(frame_wTh(frame_dir))
    out = {}
    for part, rel in (("hand", HAND_PLY), ("object", OBJECT_PLY)):
        v, f = _load_ply(frame_dir / rel)
        out[part] = mesh_to_tsdf(apply(hTw, v), f, grid, trunc, sign=sign)
    return out


def write_sdf_npz(target, hand: np.ndarray, obj: np.ndarray, grid, trunc: float) -> Path:
    """Write one ``sdf_<res>.npz`` (arrays + grid metadata) atomically (:func:`hoi_core.atomic.write_with`:
    a temporary file beside it, then a rename; nothing is left behind on failure)."""
    target = Path(target)

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, hand=hand, object=obj,
                                grid_res=np.int32(grid.res), grid_center=np.asarray(grid.center),
                                grid_side=np.float64(grid.side), trunc=np.float64(trunc),
                                frame=np.str_("h"), version=np.int32(SDF_VERSION))

    atomic.write_with(target, write)
    return target


def write_frame_sdf(frame_dir, res: int = 64, trunc: float | None = None, sign: str = "auto") -> Path:
    frame_dir = Path(frame_dir)
    trunc = DEFAULT_TRUNC if trunc is None else float(trunc)
    grids = frame_tsdf(frame_dir, res, trunc, sign)
    return write_sdf_npz(frame_dir / sdf_filename(res), grids["hand"], grids["object"], hand_grid(res), trunc)


def load_frame_sdf(path) -> dict:
    """Read an ``sdf_<res>.npz`` → {"hand", "object", "grid" (GridSpec), "trunc"}."""
    from hoi_core.geometry.grid import GridSpec

    with np.load(path, allow_pickle=False) as z:
        grid = GridSpec(int(z["grid_res"]), tuple(z["grid_center"].tolist()), float(z["grid_side"]),
                        str(z["frame"]))
        return {"hand": z["hand"], "object": z["object"], "grid": grid, "trunc": float(z["trunc"])}


def list_frames(root) -> list[Path]:
    """Every frame folder of ``root`` (:func:`hoi_core.data.frames.frame_folders`)."""
    return frame_folders(root)


def process_dataset(root, res: int = 64, trunc: float | None = None, sign: str = "auto",
                    overwrite: bool = False, progress: bool = True) -> dict:
    """TSDFs for every frame; returns {"frames", "done", "skipped", "failed": [(id, reason)]}."""
    if int(res) != res or res < 8 or res > 512:
        raise InputError(f"--res must be an integer in [8, 512], got {res}")
    g = hand_grid(int(res))
    t = DEFAULT_TRUNC if trunc is None else float(trunc)
    if not (np.isfinite(t) and t > 0.5 * g.voxel):
        raise InputError(f"--trunc must be more than half a voxel ({0.5 * g.voxel:.4g} m), got {t}")
    frames = list_frames(root)
    rep = {"frames": len(frames), "done": 0, "skipped": 0, "failed": []}
    todo = []
    for d in frames:
        if not overwrite and (d / sdf_filename(res)).is_file():
            rep["skipped"] += 1
        else:
            todo.append(d)
    it = todo
    if progress:
        from tqdm import tqdm

        it = tqdm(todo, desc=f"sdf_{res}", unit="frame")
    for d in it:
        try:
            write_frame_sdf(d, res, t, sign)
            rep["done"] += 1
        except (InputError, ValueError, OSError) as e:
            rep["failed"].append((d.name, str(e)))
    return rep
