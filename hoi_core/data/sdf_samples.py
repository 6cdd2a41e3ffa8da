"""Exact object SDF samples per frame, in the hand frame (the training targets of iHOI).

The dataset job behind ``hoi dataset sdf-samples DIR [--n 20000]`` (and ``hoi train ihoi``, for frames
that lack them; the sampling itself is :func:`hoi_core.geometry.sdf_samples.sample_mesh`) writes
``frames/<id>/sdf_samples_<n>.npz``:

    points   (n, 3) float32   hand frame h (``wTh⁻¹`` of the world-frame ``meshes/object.ply``), metres
    sdf      (n,)   float32   exact signed distance to the object mesh, negative inside, untruncated
    n_near   int              the first n_near points lie in the band: surface samples moved by a random
                              offset of length ≤ ``band`` (so |sdf| ≤ band); the rest are uniform in
                              the hand-frame grid cube (:func:`hoi_core.geometry.grid.hand_grid`)
    band, near_frac, seed, frame ("h"), version

As iHOI's data (DeepSDF sampling): most samples near the surface, where the zero level is decided,
some uniform so that empty space stays empty. Offsets are Gaussian per axis, half of the points with
σ = 3 mm and half with σ = 1 cm, each clipped to the band. Distances are exact
(:func:`hoi_core.geometry.sdf.points_sdf`). The sampling seed is derived from the frame id, so a frame
gets the same samples on every machine. Files are written atomically (a temporary name, then a
rename); frames that have the file are skipped; a frame that fails is reported and the run goes on.
The trainer packs every frame's samples into one in-memory array once, so no file is decoded per step.
"""
from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from hoi_core import atomic
from hoi_core.data import format as fmt
from hoi_core.data.frames import frame_wTh
from hoi_core.errors import InputError
from hoi_core.geometry.sdf_samples import DEFAULT_BAND, DEFAULT_N, DEFAULT_NEAR, sample_mesh

SAMPLES_VERSION = 1
TEMP_PREFIX = fmt.TEMP_PREFIX


def samples_filename(n: int) -> str:
    return f"sdf_samples_{int(n)}.npz"


def frame_seed(frame_id: str, seed: int = 0) -> int:
    return (zlib.crc32(str(frame_id).encode()) ^ (int(seed) * 0x9E3779B1)) & 0xFFFFFFFF


def object_mesh_h(frame_dir) -> tuple[np.ndarray, np.ndarray]:
    """The frame's object mesh in its hand frame (vertices float64, faces int64): the world-frame
    ``meshes/object.ply`` (the one PLY reader) mapped by ``inverse(wTh)`` (the layer's hand rule,
    :func:`hoi_core.data.frames.frame_wTh`)."""
    from hoi_core.data.ply import read_ply
    from hoi_core.geometry.transforms import apply, inverse

    frame_dir = Path(frame_dir)
    hTw = inverse(frame_wTh(frame_dir))
    m = read_ply(frame_dir / fmt.OBJECT_PLY)
    return apply(hTw, m.vertices), m.faces


def write_frame_samples(frame_dir, n: int = DEFAULT_N, near_frac: float = DEFAULT_NEAR,
                        band: float = DEFAULT_BAND, seed: int = 0) -> Path:
    frame_dir = Path(frame_dir)
    v, f = object_mesh_h(frame_dir)
    s = sample_mesh(v, f, n, near_frac, band, frame_seed(frame_dir.name, seed))
    target = frame_dir / samples_filename(n)
    with atomic.open_write(target, "wb") as fh:
        np.savez(fh, points=s["points"], sdf=s["sdf"], n_near=np.int64(s["n_near"]), band=np.float64(band),
                 near_frac=np.float64(near_frac), seed=np.int64(seed), frame=np.str_("h"),
                 version=np.int32(SAMPLES_VERSION))
    return target


def load_frame_samples(path, n: int | None = None) -> dict:
    """Read one ``sdf_samples_<n>.npz`` → {"points", "sdf", "n_near"}; InputError naming the file when
    it is unreadable, has the wrong shapes or non-finite values."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            pts, sdf, n_near = np.asarray(z["points"], np.float32), np.asarray(z["sdf"], np.float32), int(z["n_near"])
    except Exception as e:
        raise InputError(f"{path}: unreadable SDF samples ({e}); delete it and run `hoi dataset sdf-samples`") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or sdf.shape != (len(pts),) or (n is not None and len(pts) != n):
        raise InputError(f"{path}: points {pts.shape} / sdf {sdf.shape} do not match"
                         + (f" {n} samples" if n is not None else ""))
    if not (np.isfinite(pts).all() and np.isfinite(sdf).all()):
        raise InputError(f"{path}: non-finite SDF samples")
    return {"points": pts, "sdf": sdf, "n_near": n_near}


def process_dataset(frames, n: int = DEFAULT_N, overwrite: bool = False, progress: bool = True,
                    seed: int = 0) -> dict:
    """Samples for every frame folder of ``frames``; {"frames", "done", "skipped", "failed": [(id, why)]}."""
    if int(n) != n or n < 100 or n > 1_000_000:
        raise InputError(f"--n must be an integer in [100, 1000000], got {n}")
    frames = list(frames)
    rep = {"frames": len(frames), "done": 0, "skipped": 0, "failed": []}
    todo = [d for d in frames if overwrite or not (Path(d) / samples_filename(n)).is_file()]
    rep["skipped"] = len(frames) - len(todo)
    it = todo
    if progress and todo:
        from tqdm import tqdm
        it = tqdm(todo, desc=f"sdf_samples_{n}", unit="frame")
    for d in it:
        try:
            write_frame_samples(d, n, seed=seed)
            rep["done"] += 1
        except (InputError, ValueError, OSError) as e:
            rep["failed"].append((Path(d).name, str(e)))
    return rep
