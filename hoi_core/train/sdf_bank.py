"""Synthetic TSDF banks for the P-VQ-VAE (``hoi dataset sdf-bank``): shape data without rendering.

An autoencoder only needs TSDFs, and a rendered frame costs ~10 s of CPU against ~1 s for a pair of
TSDFs, so the autoencoders can see far more hands and objects than the renderer can afford. Sample
``i`` of a bank is drawn from a seed derived from (bank seed, i) only:

* a *template*: a training frame of one of the ``--templates`` datasets (its ``annotations.json``:
  the grasp's hand pose, shape and the object's pose in the hand frame). Only frames of the split
  ``--template-split`` (default ``train``) are used, so no test frame leaks into the bank;
* the hand: the template's 45-D pose plus Gaussian noise (``pose_noise`` rad), clamped to the joint
  limits, or with probability ``random_pose_prob`` a pose drawn uniformly inside the limits; shape
  ``betas ~ N(0, betas_std²)``; the built-in right hand, in its hand frame (wrist at the origin);
* the object: a new procedural instance of a category from ``categories`` (default: the ObMan
  categories the SVHO model trains on), rotated about its centre by a random rotation with
  probability ``rotate_prob`` (else it keeps the template's orientation), its centre placed at the
  template object's centre in the hand frame plus ``offset_std`` Gaussian noise;
* both TSDFs on the hand-frame grid (:func:`hoi_core.geometry.grid.hand_grid`), written exactly like
  ``hoi dataset sdf`` writes a rendered frame's.

Layout (a dataset the trainers read like a rendered one, without views)::

    BANK/bank.json                   {"format": "hoi-sdf-bank", "version", "seed", "n", "res", settings,
                                      "templates": [dataset folders]}
    BANK/index.jsonl                 {"id", "split": "train"} per finished sample (rewritten atomically)
    BANK/frames/<id>/sdf_<res>.npz   arrays hand, object (+ grid metadata)
    BANK/frames/<id>/sample.json     provenance: template frame, category, object id, pose, betas

Every file is written to a temporary name and moved into place; samples already present are skipped
(so a killed run resumes), ``--shard i/n`` splits the work between processes.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.atomic import write_text as atomic_write_text
from hoi_core.data import format as fmt
from hoi_core.data.frames import read_json as _read_json
from hoi_core.data.frames import sdf_name
from hoi_core.geometry.transforms import uniform_rotation

BANK_FORMAT = "hoi-sdf-bank"
BANK_VERSION = 1
BANK_JSON = "bank.json"


@dataclass
class BankSettings:
    res: int = 64
    categories: tuple = ()           # empty: the ObMan categories
    pose_noise: float = 0.15         # rad, per joint angle, added to the template pose
    random_pose_prob: float = 0.25   # probability of a pose drawn uniformly inside the limits
    random_pose_scale: float = 0.8
    betas_std: float = 1.0
    rotate_prob: float = 0.5
    offset_std: float = 0.01         # m
    template_split: str = "train"
    templates: tuple = field(default_factory=tuple)

    def check(self) -> "BankSettings":
        from hoi_core.objects import CATEGORIES, OBMAN_CATEGORIES

        if int(self.res) != self.res or not 8 <= self.res <= 256:
            raise InputError(f"--res must be an integer in [8, 256], got {self.res}")
        cats = tuple(self.categories) or OBMAN_CATEGORIES
        bad = [c for c in cats if c not in CATEGORIES]
        if bad:
            raise InputError(f"--categories: unknown {', '.join(bad)} (choose from {', '.join(CATEGORIES)})")
        self.categories = cats
        for name in ("pose_noise", "betas_std", "offset_std"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        for name in ("random_pose_prob", "rotate_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.random_pose_scale <= 1.0:
            raise InputError(f"random_pose_scale must be in (0, 1], got {self.random_pose_scale}")
        if not self.templates:
            raise InputError("--templates: give at least one rendered dataset (its training frames "
                             "supply grasp poses and object placements)")
        return self


@dataclass
class Template:
    frame: str
    hand_pose: np.ndarray   # (45,)
    hTo: np.ndarray         # (4,4) object -> hand frame
    o_center: np.ndarray    # (3,) the object's centre (bounding-box middle) in the hand frame


def read_templates(datasets, split: str = "train") -> list[Template]:
    """Grasp templates from the ``split`` frames of rendered datasets (annotations + object mesh)."""
    from hoi_core.data.frames import frame_wTh, list_frames

    out: list[Template] = []
    for ds in datasets:
        for fr in list_frames(ds, split):
            ann_p = fr / fmt.ANNOTATIONS_JSON
            ann = _read_json(ann_p, "template frames need annotations.json")
            wTh = frame_wTh(fr)
            try:
                wTo = np.asarray(ann["object"]["wTo"], dtype=np.float64)
                pose = np.asarray(ann["hand"]["hand_pose"], dtype=np.float64).reshape(45)
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
                raise InputError(f"{ann_p}: not a usable template ({e})") from None
            if ann["hand"].get("side", "right") != "right":
                continue  # the bank uses the right hand; left-hand frames are mirrored scenes
            hTo = np.linalg.inv(wTh) @ wTo
            c = _object_center(fr, np.linalg.inv(wTh))
            out.append(Template(str(fr), pose, hTo, c))
    if not out:
        raise InputError(f"--templates {', '.join(map(str, datasets))}: no right-hand frames in split "
                         f"{split!r} to take grasps from")
    return out


def _object_center(frame: Path, hTw: np.ndarray) -> np.ndarray:
    from hoi_core.data.frames import load_mesh, mesh_path

    p = mesh_path(frame, "object")
    if not p.is_file():
        raise InputError(f"{p}: missing (template frames need their object mesh)")
    v = load_mesh(frame, "object")[0]
    v = v @ hTw[:3, :3].T + hTw[:3, 3]
    return 0.5 * (v.min(0) + v.max(0))


PALM_CENTER = np.array([0.045, 0.0, -0.015])  # hand frame (m): between wrist and MCPs, palm side


def _resolve_overlap(v_h: np.ndarray, v_o: np.ndarray, f_o: np.ndarray, step: float = 0.003,
                     max_steps: int = 30, max_inside: float = 0.01) -> np.ndarray:
    """Move a placed object away from the palm until at most ``max_inside`` of the hand's vertices
    lie inside it (a new instance is rarely the template object's size, so the template placement
    can bury it in the hand)."""
    import trimesh

    m = trimesh.Trimesh(v_o, f_o, process=False)
    c = 0.5 * (v_o.min(0) + v_o.max(0))
    u = c - PALM_CENTER
    u = u / max(np.linalg.norm(u), 1e-9)
    shift = np.zeros(3)
    for _ in range(max_steps):
        if np.mean(m.contains(v_h - shift)) <= max_inside:
            break
        shift += step * u
    return v_o + shift


def sample_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(i), 0xBA4C]).generate_state(1, np.uint32)[0])


def make_sample(i: int, seed: int, st: BankSettings, templates: list[Template], arrays=None) -> dict:
    """Meshes (hand frame) and provenance of bank sample ``i`` (no TSDFs yet)."""
    from hoi_core.hand import limits
    from hoi_core.hand.frames import mTh
    from hoi_core.hand.numpy_hand import builtin_arrays, forward_numpy
    from hoi_core.objects import sample_object

    rng = np.random.default_rng(sample_seed(seed, i))
    r_t, r_h, r_o, r_p = (np.random.default_rng(s) for s in rng.integers(0, 2**63, size=4))
    tpl = templates[int(r_t.integers(len(templates)))]
    arrays = builtin_arrays("right") if arrays is None else arrays
    if r_h.random() < st.random_pose_prob:
        pose = limits.sample_pose(r_h, 1, scale=st.random_pose_scale)[0]
        pose_src = "uniform"
    else:
        pose = limits.clamp(tpl.hand_pose + r_h.normal(0.0, st.pose_noise, 45))
        pose_src = "template"
    betas = r_h.normal(0.0, st.betas_std, 10)
    v_m = np.asarray(forward_numpy(arrays, hand_pose=pose[None], betas=betas[None])[0]).reshape(-1, 3)
    hTm = np.linalg.inv(mTh(arrays, betas[None])[0])
    v_h = v_m @ hTm[:3, :3].T + hTm[:3, 3]

    cat = st.categories[int(r_o.integers(len(st.categories)))]
    obj = sample_object(cat, r_o)
    v_o = np.asarray(obj.vertices, dtype=np.float64)
    R = tpl.hTo[:3, :3]
    if r_p.random() < st.rotate_prob:
        R = uniform_rotation(r_p)
    v = v_o @ R.T
    v += tpl.o_center + r_p.normal(0.0, st.offset_std, 3) - 0.5 * (v.min(0) + v.max(0))
    v = _resolve_overlap(v_h, v, np.asarray(obj.faces, dtype=np.int64))
    return {"hand": (v_h, np.asarray(arrays["faces"], dtype=np.int64)),
            "object": (v, np.asarray(obj.faces, dtype=np.int64)),
            "info": {"id": f"{i:06d}", "seed": sample_seed(seed, i), "template": tpl.frame,
                     "pose_source": pose_src, "hand_pose": [float(x) for x in pose],
                     "betas": [float(x) for x in betas], "category": cat, "object_id": obj.id}}


def write_index(root: Path) -> int:
    """Rewrite ``index.jsonl`` from the finished samples (every one in split ``train``)."""
    res = _read_json(root / BANK_JSON, "the bank's settings", want_object=True)["res"]
    ids = sorted(d.name for d in (root / fmt.FRAMES).iterdir()
                 if d.is_dir() and not d.name.startswith(".") and (d / sdf_name(res)).is_file())
    atomic_write_text(root / fmt.INDEX, "".join(json.dumps({"id": i, "split": "train"}) + "\n" for i in ids))
    return len(ids)


def check_count_and_shard(n: int, shard) -> tuple[int, int]:
    """A bank's ``--n`` and ``--shard i/n`` (the sdf bank's and the grasp bank's): (i, n) or an InputError."""
    if n < 1:
        raise InputError(f"--n must be at least 1, got {n}")
    k, m = shard
    if not (m >= 1 and 0 <= k < m):
        raise InputError(f"--shard {k}/{m}: need 0 <= i < n")
    return k, m


def build_bank(out, n: int, seed: int = 0, settings: BankSettings | None = None, shard=(0, 1),
               progress: bool = True) -> dict:
    """Write (or resume) a bank of ``n`` samples; returns {"n", "written", "skipped", "failed"}."""
    from hoi_core.data.sdf import write_sdf_npz
    from hoi_core.geometry.grid import DEFAULT_TRUNC, hand_grid
    from hoi_core.geometry.sdf import mesh_to_tsdf
    from hoi_core.hand.numpy_hand import builtin_arrays

    st = (settings or BankSettings()).check()
    k, m = check_count_and_shard(n, shard)
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    (root / fmt.FRAMES).mkdir(exist_ok=True)
    meta = {"format": BANK_FORMAT, "version": BANK_VERSION, "seed": int(seed), "n": int(n),
            **{k_: (list(v) if isinstance(v, tuple) else v) for k_, v in asdict(st).items()}}
    meta["templates"] = [str(Path(t).resolve()) for t in st.templates]
    bj = root / BANK_JSON
    old = _read_json(bj, "the bank's settings", want_object=True) if bj.is_file() else None
    if old is not None:
        same = {k_: v for k_, v in old.items() if k_ != "n"} == {k_: v for k_, v in meta.items() if k_ != "n"}
        if not same:
            raise InputError(f"--out {root}: holds a bank made with other settings ({bj}); "
                             "choose another folder")
        meta["n"] = max(int(old["n"]), int(n))
    if old != meta:
        atomic_write_text(bj, json.dumps(meta, indent=1) + "\n")
    templates = read_templates(st.templates, st.template_split)
    arrays = builtin_arrays("right")
    grid = hand_grid(st.res)
    todo = [i for i in range(k, n, m) if not (root / fmt.FRAMES / f"{i:06d}" / sdf_name(st.res)).is_file()]
    rep = {"n": n, "written": 0, "skipped": len(range(k, n, m)) - len(todo), "failed": []}
    it = todo
    if progress:
        from tqdm import tqdm
        it = tqdm(todo, desc="sdf bank", unit="sample")
    for i in it:
        try:
            s = make_sample(i, seed, st, templates, arrays)
            grids = {part: mesh_to_tsdf(s[part][0], s[part][1], grid, DEFAULT_TRUNC) for part in ("hand", "object")}
            d = root / fmt.FRAMES / s["info"]["id"]
            d.mkdir(exist_ok=True)
            atomic_write_text(d / "sample.json", json.dumps(s["info"]) + "\n")
            write_sdf_npz(d / sdf_name(st.res), grids["hand"], grids["object"], grid, DEFAULT_TRUNC)
            rep["written"] += 1
        except (InputError, RuntimeError, ValueError) as e:
            rep["failed"].append((f"{i:06d}", str(e)))
    write_index(root)
    return rep
