"""Grasp banks for the G-HOP prior (``hoi dataset grasp-bank``): hand-object interactions without rendering.

The prior (docs/ghop.md) learns hand-object pairs in the hand frame. Rendering is not needed for that:
a bank object is a new procedural instance of a category, grasped by :func:`hoi_core.grasp.synthesize_grasps`
(the same optimiser as ``hoi grasp``), and every grasp becomes one training sample, the object's TSDF on the
hand-frame grid (:func:`hoi_core.geometry.grid.hand_grid`) with the hand's articulation and shape.
**The prior therefore learns this project's grasp distribution, not human grasping** — there is no human
grasp data here (docs/ghop.md says what follows from that).

Object ``i`` of a bank is drawn from a seed derived from (bank seed, i) only: its category (uniform over
``categories``), the procedural instance, the hand shape ``betas ~ N(0, betas_std²)`` and the synthesis
seed. Synthesis runs with the settings of ``hoi grasp --fast`` without the simulation (``simulate=False``):
``grasps`` diverse grasps per object, each with its static quality figures, so a trainer can filter
(:data:`DEFAULT_FILTER`).

Layout::

    BANK/bank.json               {"format": "hoi-grasp-bank", "version", "seed", "n", settings}
    BANK/objects/<id>.npz        one object: object_tsdf (K,R,R,R) float16 metres (negative inside, clipped
                                 to ±trunc) in the hand frame of each grasp; hand_pose (K,45), betas (K,10),
                                 hTo (K,4,4) object -> hand frame; max_penetration_mm, n_contact_regions (K,);
                                 vertices (N,3) float32 / faces (F,3) int32 (object frame); meta (JSON string:
                                 id, seed, category, object id, grid, seconds)

Every file is written to a temporary name and moved into place; objects already present are skipped (a
killed run resumes), ``--shard i/n`` splits the objects between processes.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError

BANK_FORMAT = "hoi-grasp-bank"
BANK_VERSION = 1
BANK_JSON = "bank.json"
OBJECTS = "objects"
#: samples a trainer keeps by default: at most this deep inside the object (mm) and touching it with at
#: least this many hand regions (the statics of ``hoi grasp``'s goals, a little looser: the fast settings
#: miss the 2 mm goal by a fraction of a millimetre on many concave objects)
DEFAULT_FILTER = {"max_penetration_mm": 5.0, "min_contact_regions": 2}


@dataclass
class GraspBankSettings:
    res: int = 64
    categories: tuple = ()          # empty: every category
    grasps: int = 6                 # grasps synthesised per object
    betas_std: float = 0.8

    def check(self) -> "GraspBankSettings":
        from hoi_core.objects import CATEGORIES

        if int(self.res) != self.res or not 8 <= self.res <= 256:
            raise InputError(f"--res must be an integer in [8, 256], got {self.res}")
        cats = tuple(self.categories) or CATEGORIES
        bad = [c for c in cats if c not in CATEGORIES]
        if bad:
            raise InputError(f"--categories: unknown {', '.join(bad)} (choose from {', '.join(CATEGORIES)})")
        self.categories = cats
        if int(self.grasps) != self.grasps or not 1 <= self.grasps <= 64:
            raise InputError(f"--grasps must be an integer in [1, 64], got {self.grasps}")
        if not (np.isfinite(self.betas_std) and self.betas_std >= 0):
            raise InputError(f"betas_std must be a finite number >= 0, got {self.betas_std}")
        return self


def object_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(i), 0x6A0F]).generate_state(1, np.uint32)[0])


def make_object(i: int, seed: int, st: GraspBankSettings, model=None) -> dict:
    """Bank object ``i``: its mesh, grasps and their TSDFs in the hand frame (arrays of one npz)."""
    from hoi_core.geometry.grid import DEFAULT_TRUNC, hand_grid
    from hoi_core.geometry.sdf import mesh_to_tsdf
    from hoi_core.grasp.synthesize import synthesize_grasps
    from hoi_core.objects import sample_object

    t0 = time.perf_counter()
    s = object_seed(seed, i)
    r_c, r_o, r_h, r_g = (np.random.default_rng(x) for x in np.random.default_rng(s).integers(0, 2**63, size=4))
    cat = st.categories[int(r_c.integers(len(st.categories)))]
    obj = sample_object(cat, r_o)
    betas = r_h.normal(0.0, st.betas_std, 10)
    ov = np.asarray(obj.vertices, dtype=np.float64)
    of = np.asarray(obj.faces, dtype=np.int64)
    grasps = synthesize_grasps((ov, of), n=st.grasps, rng=r_g, hand_model=model, fast=True, simulate=False,
                               volume=False, betas=betas)
    t_syn = time.perf_counter() - t0
    grid = hand_grid(st.res)
    tsdf, hp, be, hTo, pen, reg = [], [], [], [], [], []
    for g in grasps:
        T = np.linalg.inv(np.asarray(g.oTh, dtype=np.float64))      # hTo: object -> hand frame
        v_h = ov @ T[:3, :3].T + T[:3, 3]
        tsdf.append(mesh_to_tsdf(v_h, of, grid, DEFAULT_TRUNC).astype(np.float16))
        hp.append(g.hand_pose), be.append(g.betas), hTo.append(T)
        pen.append(g.quality["max_penetration_mm"]), reg.append(g.quality["n_contact_regions"])
    meta = {"id": f"{i:06d}", "seed": s, "category": cat, "object_id": obj.id, "grid": grid.to_dict(),
            "trunc": DEFAULT_TRUNC, "seconds": {"synthesis": t_syn, "total": time.perf_counter() - t0},
            "init": [g.init for g in grasps]}
    return {"object_tsdf": np.stack(tsdf), "hand_pose": np.asarray(hp, np.float32),
            "betas": np.asarray(be, np.float32), "hTo": np.asarray(hTo, np.float64),
            "max_penetration_mm": np.asarray(pen, np.float32), "n_contact_regions": np.asarray(reg, np.int32),
            "vertices": ov.astype(np.float32), "faces": of.astype(np.int32), "meta": np.array(json.dumps(meta))}


def _write_npz(path: Path, arrays: dict) -> None:
    from hoi_core import atomic

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    atomic.write_with(path, write)


def build_grasp_bank(out, n: int, seed: int = 0, settings: GraspBankSettings | None = None, shard=(0, 1),
                     progress: bool = True) -> dict:
    """Write (or resume) a bank of ``n`` objects; returns {"n", "written", "skipped", "failed", "samples"}."""
    from hoi_core import atomic
    from hoi_core.hand import HandModel

    from hoi_core.train.sdf_bank import check_count_and_shard

    st = (settings or GraspBankSettings()).check()
    k, m = check_count_and_shard(n, shard)
    root = Path(out)
    meta = {"format": BANK_FORMAT, "version": BANK_VERSION, "seed": int(seed), "n": int(n),
            **{k_: (list(v) if isinstance(v, tuple) else v) for k_, v in asdict(st).items()}}
    bj = root / BANK_JSON
    if bj.is_file():
        old = read_bank_json(root)
        if {a: b for a, b in old.items() if a != "n"} != {a: b for a, b in meta.items() if a != "n"}:
            raise InputError(f"--out {root}: holds a grasp bank made with other settings ({bj}); "
                             "choose another folder")
        meta["n"] = max(int(old["n"]), int(n))
    elif root.exists() and any(not p.name.startswith(".") and p.name != OBJECTS for p in root.iterdir()):
        raise InputError(f"--out {root}: exists and is not a grasp bank (no {BANK_JSON}); choose another folder")
    if not bj.is_file() or read_bank_json(root) != meta:  # shards started together write the same bytes
        atomic.write_text(bj, json.dumps(meta, indent=1) + "\n")
    (root / OBJECTS).mkdir(exist_ok=True)
    model = HandModel.builtin("right")
    todo = [i for i in range(k, n, m) if not (root / OBJECTS / f"{i:06d}.npz").is_file()]
    rep = {"n": n, "written": 0, "skipped": len(range(k, n, m)) - len(todo), "failed": [], "samples": 0}
    it = todo
    if progress:
        from tqdm import tqdm
        it = tqdm(todo, desc="grasp bank", unit="object")
    for i in it:
        try:
            arrays = make_object(i, seed, st, model)
        except (RuntimeError, ValueError, InputError) as e:  # a generator or synthesis failure: count it, go on
            rep["failed"].append((f"{i:06d}", str(e)))
            continue
        _write_npz(root / OBJECTS / f"{i:06d}.npz", arrays)
        rep["written"] += 1
        rep["samples"] += len(arrays["hand_pose"])
    return rep


def read_bank_json(root) -> dict:
    from hoi_core.data.frames import read_json as _read_json

    p = Path(root) / BANK_JSON
    doc = _read_json(p, "a grasp bank needs bank.json")
    if not isinstance(doc, dict) or doc.get("format") != BANK_FORMAT:
        raise InputError(f"{p}: not a grasp bank (format {doc.get('format') if isinstance(doc, dict) else None!r},"
                         f" expected {BANK_FORMAT!r})")
    if doc.get("version") != BANK_VERSION:
        raise InputError(f"{p}: grasp bank version {doc.get('version')!r}, this toolkit reads {BANK_VERSION}")
    return doc


@dataclass
class BankSamples:
    """Every kept grasp of one or more banks, in memory (the prior's training set)."""
    object_tsdf: np.ndarray     # (N,R,R,R) float16 metres
    hand_pose: np.ndarray       # (N,45) float32
    betas: np.ndarray           # (N,10) float32
    category: np.ndarray        # (N,) int64 index into hoi_core.objects.CATEGORIES
    object_index: np.ndarray    # (N,) int64 running index of the source object
    trunc: float
    res: int
    kept: int
    total: int

    def __len__(self) -> int:
        return len(self.hand_pose)


def load_samples(banks, max_penetration_mm: float = DEFAULT_FILTER["max_penetration_mm"],
                 min_contact_regions: int = DEFAULT_FILTER["min_contact_regions"], limit: int | None = None) -> BankSamples:
    """All grasps of ``banks`` (folders) that pass the filter; InputError naming the file on a bad one."""
    from hoi_core.objects import CATEGORIES

    parts = {k: [] for k in ("object_tsdf", "hand_pose", "betas", "category", "object_index")}
    res = trunc = None
    total = 0
    n_obj = 0
    for b in banks:
        root = Path(b)
        doc = read_bank_json(root)
        files = sorted((root / OBJECTS).glob("*.npz"))
        if not files:
            raise InputError(f"{root}: grasp bank without objects (run `hoi dataset grasp-bank` first)")
        if res is None:
            res = int(doc["res"])
        elif int(doc["res"]) != res:
            raise InputError(f"{root}: grid resolution {doc['res']} differs from the other banks' {res}")
        for f in files:
            try:
                with np.load(f, allow_pickle=False) as z:
                    meta = json.loads(str(z["meta"]))
                    keep = (z["max_penetration_mm"] <= max_penetration_mm) & (z["n_contact_regions"] >= min_contact_regions)
                    total += len(keep)
                    if not keep.any():
                        continue
                    parts["object_tsdf"].append(z["object_tsdf"][keep])
                    parts["hand_pose"].append(z["hand_pose"][keep])
                    parts["betas"].append(z["betas"][keep])
            except (OSError, KeyError, ValueError, json.JSONDecodeError) as e:
                raise InputError(f"{f}: unreadable grasp-bank object ({e})") from None
            trunc = float(meta["trunc"])
            parts["category"].append(np.full(int(keep.sum()), CATEGORIES.index(meta["category"]), np.int64))
            parts["object_index"].append(np.full(int(keep.sum()), n_obj, np.int64))
            n_obj += 1
            if limit is not None and sum(len(p) for p in parts["hand_pose"]) >= limit:
                break
    if not parts["hand_pose"]:
        raise InputError(f"{', '.join(map(str, banks))}: no grasp passes the filter (max penetration "
                         f"{max_penetration_mm} mm, >= {min_contact_regions} contact regions)")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    if limit is not None:
        cat = {k: v[:limit] for k, v in cat.items()}
    return BankSamples(**cat, trunc=trunc, res=res, kept=len(cat["hand_pose"]), total=total)
