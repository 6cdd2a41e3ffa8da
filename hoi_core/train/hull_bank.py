"""Training pairs for the hull resolver without rendering (``hoi dataset hull-bank``).

A rendered frame costs ~10 s of CPU; a ray-cast label image of the same scene costs milliseconds, and
the hull only needs labels. Sample ``i`` of a bank is drawn from a seed derived from (bank seed, i) only:

* a *template*: a training frame (split ``template_split``, right hand) of one of the ``templates``
  datasets: its ``wTh``, its hand and object meshes (``meshes/*.ply``, world frame), its table and
  distractors (``scene.json``);
* with probability ``new_object_prob`` the hand and object are replaced by a *new* pair drawn exactly
  as ``hoi dataset sdf-bank`` draws one (:func:`hoi_core.train.sdf_bank.make_sample`: the template's
  grasp with pose noise or a random pose, random shape, a new procedural object of ``categories`` placed
  where the template's was), placed in the world by the template's ``wTh``; the table (when the
  template has one) moves down to the pair's lowest point if the new pair would cross it, and
  ``distractors`` (min, max) new procedural distractors stand on it around the pair
  (:func:`hoi_core.scene.sample.place_distractors`). Otherwise the template's own scene is used;
* a random DexYCB-like rig (:func:`hoi_core.scene.sample.sample_rig`, the renderer's ``dexycb`` rig:
  ``views`` cameras, ``distance`` m from the wrist, horizontal FOV ``hfov_deg``, square images of a
  side drawn from ``size``, never below the table);
* labels (0 background, 1 hand, 2 object, 3 distractor, 4 table) by ray casting the whole scene
  (:mod:`hoi_core.estimate.raycast`), then, per view with probability ``corrupt_prob``, segmentation-
  like damage: each class eroded (its border pixels take the nearest other class) or dilated by
  0–``morph_px`` px, and 0–``blobs`` random discs (radius 1.5–5 px) relabelled;
* the "fitted" hand: the true hand moved by a random rigid offset (≤ ``hand_jitter_m`` translation,
  ≤ ``hand_jitter_deg`` rotation about its centroid); its depth maps and interior feed the hull and its
  TSDF is the hand input channel;
* the hull (:func:`hoi_core.estimate.hull.occlusion_hull`, ``HullParams()`` defaults) on the 64³ hand
  grid, turned into the resolver's 7 input channels (:func:`hoi_core.models.resolver.features`); the
  target is the true object's TSDF / trunc on the same grid (:func:`hoi_core.geometry.sdf.mesh_to_tsdf`).

Layout::

    BANK/bank.json                 {"format": "hoi-hull-bank", "version", "seed", "n", "shard_size",
                                    settings, "templates": [...], "channels": [...], "hull_params"}
    BANK/shards/shard_00000.npz    x (m,7,R,R,R) float16, y (m,R,R,R) float16 (object TSDF / trunc),
                                   ids (m,) int64, n_views (m,) int8, source (m,) str, template (m,) str
    BANK/failures.jsonl            samples that needed another draw (id, attempt, reason)

Shard ``k`` holds samples ``k*shard_size .. (k+1)*shard_size - 1``. Each shard is written to a temporary
file and moved into place, so a killed run resumes at the first missing shard; ``--shard i/n`` lets
``n`` processes share the work (shard ``k`` belongs to process ``k % n``). A sample whose draw fails
(a rig that cannot clear the table, a degenerate mesh) is redrawn from (seed, i, attempt) — the same
seed always gives the same bank.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.cli.args import in_shard
from hoi_core.geometry.transforms import axis_angle_to_matrix
from hoi_core import atomic
from hoi_core.data.frames import read_json as _read_json

BANK_FORMAT = "hoi-hull-bank"
BANK_VERSION = 1
BANK_JSON = "bank.json"
SHARDS = "shards"


@dataclass
class HullBankSettings:
    res: int = 64
    views: tuple = (2, 8)              # (min, max) cameras, inclusive
    size: tuple = (192, 256)           # (min, max) square image side in pixels
    distance: tuple = (0.5, 0.9)       # m, camera to wrist
    hfov_deg: tuple = (30.0, 45.0)
    new_object_prob: float = 0.5       # replace the template's pair by a new sdf-bank-style pair
    categories: tuple = ()             # new objects' categories (empty: the ObMan ones)
    distractors: tuple = (0, 3)        # new distractors around a new pair (min, max)
    corrupt_prob: float = 0.6          # per view: damage the labels like a segmenter would
    morph_px: int = 2
    blobs: int = 2
    hand_jitter_m: float = 0.003
    hand_jitter_deg: float = 2.0
    template_split: str = "train"
    templates: tuple = field(default_factory=tuple)

    def check(self) -> "HullBankSettings":
        from hoi_core.objects import CATEGORIES, OBMAN_CATEGORIES

        if int(self.res) != self.res or not 16 <= self.res <= 128:
            raise InputError(f"--res must be an integer in [16, 128], got {self.res}")
        for name, lo in (("views", 1), ("size", 16), ("distractors", 0)):
            a, b = getattr(self, name)
            if int(a) != a or int(b) != b or not lo <= a <= b:
                raise InputError(f"{name} must be integers {lo} <= min <= max, got {getattr(self, name)}")
        for name in ("distance", "hfov_deg"):
            a, b = getattr(self, name)
            if not (np.isfinite(a) and np.isfinite(b) and 0 < a <= b):
                raise InputError(f"{name} must be 0 < min <= max, got {getattr(self, name)}")
        for name in ("new_object_prob", "corrupt_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("morph_px", "blobs"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                raise InputError(f"{name} must be an integer >= 0, got {getattr(self, name)}")
        for name in ("hand_jitter_m", "hand_jitter_deg"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        cats = tuple(self.categories) or OBMAN_CATEGORIES
        bad = [c for c in cats if c not in CATEGORIES]
        if bad:
            raise InputError(f"--categories: unknown {', '.join(bad)} (choose from {', '.join(CATEGORIES)})")
        self.categories = cats
        if not self.templates:
            raise InputError("--templates: give at least one rendered dataset (its training frames supply "
                             "hands, objects, poses and scenes)")
        for name in ("views", "size", "distance", "hfov_deg", "distractors", "templates"):
            setattr(self, name, tuple(getattr(self, name)))
        return self


def sample_seed(seed: int, i: int, attempt: int = 0) -> int:
    return int(np.random.SeedSequence([int(seed), int(i), int(attempt), 0x4011]).generate_state(1, np.uint32)[0])


# ----------------------------------------------------------------------------------------------
# one sample
# ----------------------------------------------------------------------------------------------
def _apply(T, p):
    return np.asarray(p, np.float64) @ T[:3, :3].T + T[:3, 3]


def _rotation(axis, ang):
    """Rotation by ``ang`` radians about ``axis``."""
    return axis_angle_to_matrix(np.asarray(axis, float) / max(np.linalg.norm(axis), 1e-12) * ang)


def _table_mesh(spec_table, z: float):
    hx, hy = float(spec_table["size"][0]) / 2, float(spec_table["size"][1]) / 2
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float64)
    T = np.asarray(spec_table["wTt"], np.float64).copy()
    v = _apply(T, v)
    v[:, 2] = z
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def corrupt_labels(lab: np.ndarray, rng: np.random.Generator, morph_px: int = 2, blobs: int = 2) -> np.ndarray:
    """Segmentation-like damage to a label image (see module doc); a new array."""
    from scipy import ndimage

    out = lab.copy()
    for c in rng.permutation([1, 2, 3]):
        k = int(rng.integers(-morph_px, morph_px + 1))
        m = out == c
        if k == 0 or not m.any():
            continue
        if k > 0:
            grow = ndimage.binary_dilation(m, iterations=k) & ~m
            out[grow] = c
        else:
            shrink = m & ~ndimage.binary_erosion(m, iterations=-k, border_value=1)
            if shrink.any() and (~m).any():
                _, (iy, ix) = ndimage.distance_transform_edt(m, return_indices=True)
                out[shrink] = out[iy[shrink], ix[shrink]]
    fg = np.nonzero(lab > 0)
    H, W = lab.shape
    for _ in range(int(rng.integers(0, blobs + 1))):
        if len(fg[0]) == 0:
            break
        j = int(rng.integers(len(fg[0])))
        cy, cx = fg[0][j] + rng.normal(0, 4), fg[1][j] + rng.normal(0, 4)
        r = rng.uniform(1.5, 5.0)
        y0, y1 = max(0, int(cy - r - 1)), min(H, int(cy + r + 2))
        x0, x1 = max(0, int(cx - r - 1)), min(W, int(cx + r + 2))
        if y0 >= y1 or x0 >= x1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        disc = (yy + 0.5 - cy) ** 2 + (xx + 0.5 - cx) ** 2 < r * r
        out[y0:y1, x0:x1][disc] = int(rng.choice([0, 1, 2, 3], p=[0.4, 0.2, 0.3, 0.1]))
    return out


class _Templates:
    """Template frames (right hand, split) with their sdf-bank templates, loaded once."""

    def __init__(self, st: HullBankSettings):
        from hoi_core.train.sdf_bank import read_templates

        self.items = read_templates(st.templates, st.template_split)
        self.st = st

    def __len__(self):
        return len(self.items)


def _scene_from_template(tpl, rng, st: HullBankSettings, arrays) -> dict:
    """World-frame labelled meshes, wTh, the hand and object in the hand frame, and what was used."""
    from hoi_core.data.frames import frame_wTh
    from hoi_core.estimate.raycast import frame_meshes
    from hoi_core.train.sdf_bank import BankSettings, make_sample

    frame = Path(tpl.frame)
    ann = _read_json(frame / "annotations.json", "the template's annotations")
    wTh = frame_wTh(frame)   # the layer's hand rule (a finite 4x4, float64)
    spec = _read_json(frame / "scene.json", "the template's SceneSpec")
    if rng.random() < st.new_object_prob:
        bs = BankSettings(categories=st.categories, templates=st.templates, template_split=st.template_split)
        bs.categories = tuple(st.categories)
        s = make_sample(int(rng.integers(2 ** 31)), int(rng.integers(2 ** 31)), bs, [tpl], arrays)
        hand_h, obj_h = s["hand"], s["object"]
        hand_w = (_apply(wTh, hand_h[0]), hand_h[1])
        obj_w = (_apply(wTh, obj_h[0]), obj_h[1])
        meshes = [(hand_w[0], hand_w[1], 1), (obj_w[0], obj_w[1], 2)]
        table_z = None
        if spec.get("table") is not None:
            low = min(hand_w[0][:, 2].min(), obj_w[0][:, 2].min())
            table_z = min(0.0, float(low) - 0.002)
            meshes.append((*_table_mesh(spec["table"], table_z), 4))
            nd = int(rng.integers(st.distractors[0], st.distractors[1] + 1))
            if nd:
                from hoi_core.objects import CATEGORIES
                from hoi_core.scene.sample import place_distractors, xy_disc

                keep = [xy_disc(np.concatenate([obj_w[0], hand_w[0]]))]
                tsize = spec["table"]["size"]
                placed, _ = place_distractors(rng, nd, CATEGORIES, keep, table_size=(min(tsize) * 0.9,) * 2,
                                              table_z=table_z)
                for dobj, dT in placed:
                    meshes.append((_apply(dT, dobj.vertices), np.asarray(dobj.faces, np.int64), 3))
        source = f"new:{s['info']['category']}"
    else:
        meshes = frame_meshes(frame)
        hTw = np.linalg.inv(wTh)
        hand_h = (_apply(hTw, meshes[0][0]), meshes[0][1])
        obj_h = (_apply(hTw, meshes[1][0]), meshes[1][1])
        table_z = 0.0 if spec.get("table") is not None else None
        source = f"template:{ann.get('object', {}).get('category', '?')}"
    return {"meshes": meshes, "wTh": wTh, "hand_h": hand_h, "obj_h": obj_h, "table_z": table_z,
            "source": source, "template": str(frame)}


def make_hull_sample(i: int, seed: int, st: HullBankSettings, templates: _Templates, arrays=None,
                     attempt: int = 0, return_hull: bool = False) -> dict:
    """Inputs ``x`` (7,R,R,R) float16 and target ``y`` (R,R,R) float16 of bank sample ``i``."""
    from hoi_core.estimate.hull import HullParams, occlusion_hull
    from hoi_core.estimate.raycast import Raycaster
    from hoi_core.geometry.grid import DEFAULT_TRUNC, hand_grid
    from hoi_core.geometry.sdf import mesh_to_tsdf
    from hoi_core.hand.numpy_hand import builtin_arrays
    from hoi_core.models.resolver import features
    from hoi_core.scene.sample import sample_rig

    arrays = builtin_arrays("right") if arrays is None else arrays
    rng = np.random.default_rng(sample_seed(seed, i, attempt))
    r_t, r_s, r_rig, r_c, r_j = (np.random.default_rng(s) for s in rng.integers(0, 2 ** 63, size=5))
    tpl = templates.items[int(r_t.integers(len(templates)))]
    sc = _scene_from_template(tpl, r_s, st, arrays)
    wTh = sc["wTh"]
    hand_w = sc["meshes"][0]
    n_views = int(r_rig.integers(st.views[0], st.views[1] + 1))
    side = int(r_rig.integers(st.size[0], st.size[1] + 1))
    cams = sample_rig(r_rig, wTh[:3, 3], hand_w[0].mean(0), "dexycb", n_views, side, side,
                      st.distance, st.hfov_deg, sc["table_z"])
    rc = Raycaster(sc["meshes"])
    labels = []
    for c in cams:
        lab, _ = rc.render(c["K"], c["cTw"], side, side)
        if r_c.random() < st.corrupt_prob:
            lab = corrupt_labels(lab, r_c, st.morph_px, st.blobs)
        labels.append(lab)
    # the "fitted" hand: the true one moved rigidly by a few millimetres / degrees
    hv, hf = sc["hand_h"]
    ctr = hv.mean(0)
    R = _rotation(r_j.normal(size=3), np.radians(r_j.uniform(0, st.hand_jitter_deg)))
    d = r_j.normal(size=3)
    t = d / max(np.linalg.norm(d), 1e-12) * r_j.uniform(0, st.hand_jitter_m)
    hv_fit = (hv - ctr) @ R.T + ctr + t
    rh = Raycaster([(_apply(wTh, hv_fit), hf, 1)])
    hand_depth = [rh.render(c["K"], c["cTw"], side, side)[1] for c in cams]
    grid = hand_grid(st.res)
    hand_tsdf = mesh_to_tsdf(hv_fit, hf, grid, DEFAULT_TRUNC)
    views = [dict(K=c["K"], cTw=c["cTw"], width=side, height=side, labels=lab) for c, lab in zip(cams, labels)]
    hull = occlusion_hull(views, wTh, grid, hand_depth=hand_depth, hand_inside=hand_tsdf < 0, params=HullParams())
    x = features(hull, hand_tsdf, DEFAULT_TRUNC)
    y = mesh_to_tsdf(sc["obj_h"][0], sc["obj_h"][1], grid, DEFAULT_TRUNC) / DEFAULT_TRUNC
    out = {"x": x.astype(np.float16), "y": np.asarray(y, np.float32).astype(np.float16), "id": int(i),
           "n_views": n_views, "source": sc["source"], "template": sc["template"]}
    if return_hull:
        out.update(hull=hull, hand_tsdf=hand_tsdf, obj_h=sc["obj_h"], views=views, hand_depth=hand_depth)
    return out


# ----------------------------------------------------------------------------------------------
# the bank
# ----------------------------------------------------------------------------------------------
def shard_path(root: Path, k: int) -> Path:
    return Path(root) / SHARDS / f"shard_{k:05d}.npz"


def _write_shard(path: Path, samples: list[dict]) -> None:
    with atomic.open_write(path, "wb") as fh:
        np.savez_compressed(
            fh, x=np.stack([s["x"] for s in samples]), y=np.stack([s["y"] for s in samples]),
            ids=np.array([s["id"] for s in samples], np.int64),
            n_views=np.array([s["n_views"] for s in samples], np.int8),
            source=np.array([s["source"] for s in samples]), template=np.array([s["template"] for s in samples]))


def build_hull_bank(out, n: int, seed: int = 0, settings: HullBankSettings | None = None, shard=(0, 1),
                    shard_size: int = 32, progress: bool = True, max_attempts: int = 4) -> dict:
    """Write (or resume) a bank of ``n`` samples; returns {"n", "shards", "written", "skipped", "redrawn",
    "failed"} (counts of shards written/skipped and of samples redrawn/failed)."""
    import time

    from hoi_core.hand.numpy_hand import builtin_arrays
    from hoi_core.models.resolver import CHANNELS

    st = (settings or HullBankSettings()).check()
    if int(n) != n or n < 1:
        raise InputError(f"--n must be a positive integer, got {n}")
    if int(shard_size) != shard_size or shard_size < 1:
        raise InputError(f"shard_size must be a positive integer, got {shard_size}")
    k_proc, m_proc = shard
    if not (m_proc >= 1 and 0 <= k_proc < m_proc):
        raise InputError(f"--shard {k_proc}/{m_proc}: need 0 <= i < n")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    meta = {"format": BANK_FORMAT, "version": BANK_VERSION, "seed": int(seed), "n": int(n),
            "shard_size": int(shard_size), "channels": list(CHANNELS), "target": "object_tsdf / trunc",
            "trunc": 0.02, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(st).items()}}
    meta["templates"] = [str(Path(t).resolve()) for t in st.templates]
    from hoi_core.estimate.hull import HullParams

    meta["hull_params"] = asdict(HullParams())
    bj = root / BANK_JSON
    old = _read_json(bj, "the bank's settings", want_object=True) if bj.is_file() else None
    if old is not None:
        if "hull_params" not in old:   # a bank written before the hull parameters were recorded
            meta.pop("hull_params")
        if {k: v for k, v in old.items() if k != "n"} != {k: v for k, v in meta.items() if k != "n"}:
            raise InputError(f"--out {root}: holds a hull bank made with other settings ({bj}); "
                             "choose another folder")
        meta["n"] = max(int(old["n"]), int(n))
    if old != meta:
        atomic.write_text(bj, json.dumps(meta, indent=1) + "\n")
    templates = _Templates(st)
    arrays = builtin_arrays("right")
    n_shards = (int(n) + shard_size - 1) // shard_size
    mine = [k for k in range(n_shards) if in_shard(k, (k_proc, m_proc))]
    todo = [k for k in mine if not shard_path(root, k).is_file()]
    rep = {"n": int(n), "shards": n_shards, "written": 0, "skipped": len(mine) - len(todo), "redrawn": 0,
           "failed": []}
    t0 = time.perf_counter()
    done_samples = 0
    total_samples = sum(min(n, (k + 1) * shard_size) - k * shard_size for k in todo)
    for k in todo:
        samples, fails = [], []
        for i in range(k * shard_size, min(n, (k + 1) * shard_size)):
            s = None
            for attempt in range(max_attempts):
                try:
                    s = make_hull_sample(i, seed, st, templates, arrays, attempt)
                    break
                except (HoiError, ValueError, RuntimeError) as e:   # InputError is both
                    fails.append({"id": i, "attempt": attempt, "reason": f"{type(e).__name__}: {e}"})
            if s is None:
                rep["failed"].append(i)
            else:
                samples.append(s)
            done_samples += 1
            if progress and done_samples % 8 == 0:
                el = time.perf_counter() - t0
                print(f"hull bank: {done_samples}/{total_samples} samples, {el / done_samples:.2f} s/sample, "
                      f"eta {(total_samples - done_samples) * el / done_samples / 60:.1f} min", flush=True)
        rep["redrawn"] += sum(1 for f in fails if f["id"] not in rep["failed"])
        if fails:
            with open(root / "failures.jsonl", "a", encoding="utf-8") as fh:
                for f in fails:
                    fh.write(json.dumps(f) + "\n")
        if samples:
            _write_shard(shard_path(root, k), samples)
            rep["written"] += 1
    return rep


def load_bank(bank_dirs, max_samples: int | None = None) -> dict:
    """All shards of one or more banks in memory: {"x" (N,7,R,R,R) float16, "y" (N,R,R,R) float16,
    "n_views", "source", "bank"}; raises InputError naming a bank without shards or a corrupt shard."""
    xs, ys, nv, src = [], [], [], []
    res = None
    hull_params = None
    for b in ([bank_dirs] if isinstance(bank_dirs, (str, os.PathLike)) else list(bank_dirs)):
        root = Path(b)
        if not (root / BANK_JSON).is_file():
            raise InputError(f"--bank {root}: not a hull bank (no {BANK_JSON}; write one with `hoi dataset hull-bank`)")
        meta = _read_json(root / BANK_JSON, "a hull bank's settings", want_object=True)
        if meta.get("format") != BANK_FORMAT or meta.get("version") != BANK_VERSION:
            raise InputError(f"--bank {root}: format {meta.get('format')!r} v{meta.get('version')}, "
                             f"expected {BANK_FORMAT} v{BANK_VERSION}")
        if res is not None and meta["res"] != res:
            raise InputError(f"--bank {root}: resolution {meta['res']} differs from the other banks' {res}")
        res = meta["res"]
        hull_params = meta.get("hull_params", hull_params)
        shards = sorted((root / SHARDS).glob("shard_*.npz")) if (root / SHARDS).is_dir() else []
        if not shards:
            raise InputError(f"--bank {root}: no shards yet")
        for p in shards:
            try:
                with np.load(p, allow_pickle=False) as z:
                    xs.append(z["x"])
                    ys.append(z["y"])
                    nv.append(z["n_views"])
                    src.append(z["source"])
            except (OSError, ValueError, KeyError) as e:
                raise InputError(f"{p}: unreadable shard ({e})") from None
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    if max_samples:
        x, y = x[:max_samples], y[:max_samples]
    return {"x": x, "y": y, "n_views": np.concatenate(nv)[:len(x)], "source": np.concatenate(src)[:len(x)],
            "res": res, "hull_params": hull_params}
