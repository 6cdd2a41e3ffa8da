"""Job files (TOML): what a dataset job plans and renders. Reference: docs/jobs.md.

::

    [job]
    name = "demo"          # free text
    frames = 2             # number of frames (1 - 1000000)
    seed = 7               # frame i is planned from seed (seed, i): shards and reruns agree

    [render]
    width = 128            # pixels
    height = 128
    samples = 8            # Cycles samples per pixel
    denoise = false        # OIDN denoising
    device = "auto"        # "auto" | "cpu" | "gpu" (read by the renderer)
    threads = 0            # render threads, 0 = all (read by the renderer)

    [scene]
    views = 8              # cameras per frame
    rig = "dexycb"         # "dexycb" (cameras 0.5-1.2 m around the hand) | "obman" (one close view)
    clutter = [0, 3]       # distractors per frame: an int or [min, max] (0 - 32)
    side = "right"         # "right" | "left" | "random"
    held_prob = 0.5        # probability that the object is lifted off the table
    table = true
    distance = [0.5, 1.2]  # camera-wrist distance range (m)
    hfov_deg = [40, 70]    # horizontal field of view range (degrees)
    world_image_prob = 0.3 # probability of a picture background

    [objects]
    categories = ["obman"]     # category names, or the groups "obman", "unseen", "all"
    meshes = []                # mesh files (OBJ/PLY/STL/GLB), relative to the job file
    mesh_units = "m"           # their length unit: m, cm, mm, in
    mesh_scale_to = 0.15       # optional: rescale so the longest side is this many metres (0.01-1);
                               # without it, a mesh's longest side must be 1 cm - 1 m in mesh_units
    distractors = ["all"]      # categories of clutter objects
    pool = "auto"              # procedural objects per category drawn once per job, frames pick
                               # one each: "auto" (about 4 frames per object, at least 8 objects),
                               # N, or 0 (a new object every frame)

    [splits]
    train = 0.8                # fractions, summing to 1
    val = 0.1
    test = 0.1
    test_categories = []       # optional unseen-category split: test frames use only these,
                               # train/val frames never do

    [hand]
    mano = "MANO_RIGHT.pkl"    # optional: the user's MANO file (or the folder holding MANO_RIGHT.pkl
                               # / MANO_LEFT.pkl), relative to the job file: grasps, renders and labels
                               # use MANO's 778-vertex hand (annotations "model": "mano"); without it,
                               # the built-in hand. The file is read, never copied.

    [grasp]
    fast = true                # fast grasp synthesis settings
    candidates = 4             # grasps synthesised per object (the best is used; 1 - 64)
    attempts = 3               # objects tried per frame before the frame counts as failed (1 - 20)
    require_goals = false      # only grasps meeting every quality goal (penetration <= 2 mm,
                               # >= 3 contact regions, distance <= 5 mm, sim displacement <= 2 cm);
                               # false: the best grasp passing a relaxed gate (<= 5 mm, >= 2 regions)
    library = true             # grasps from per-object libraries, synthesised once and cached on
                               # disk (DIR/grasps or --grasp-cache); false: synthesise every frame
    library_size = 4           # grasps synthesised into each object's library (1 - 64)
    jitter = 1.0               # per-frame perturbation of a library grasp (re-checked); 0: none
"""
from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from hoi_core.errors import InputError

if TYPE_CHECKING:  # imported lazily at run time (it pulls in the samplers)
    from hoi_core.scene.compose import SceneSettings

SPLITS = ("train", "val", "test")

_SCHEMA = {
    "job": {"name": str, "frames": int, "seed": int, "description": str},
    "render": {"width": int, "height": int, "samples": int, "denoise": bool, "device": str,
               "threads": int},
    "scene": {"views": int, "rig": str, "clutter": "intrange", "side": str, "held_prob": float,
              "table": bool, "distance": "range", "hfov_deg": "range", "world_image_prob": float,
              "lift": "range"},
    "objects": {"categories": "strlist", "meshes": "strlist", "distractors": "strlist",
                "mesh_units": str, "mesh_scale_to": float, "pool": "pool"},
    "splits": {"train": float, "val": float, "test": float, "test_categories": "strlist"},
    "grasp": {"fast": bool, "candidates": int, "attempts": int, "require_goals": bool, "library": bool,
              "library_size": int, "jitter": float},
    "hand": {"mano": str},
}
_REQUIRED = {"job": ("frames", "seed")}

#: Upper bounds (docs/jobs.md): frame ids have six digits (000000-999999); clutter beyond what a
#: table holds only costs planning time (hoi_core.scene.sample.MAX_CLUTTER); grasps synthesised per
#: object and objects tried per frame grow time and memory linearly (1e9 candidates asked 149 GiB).
MAX_FRAMES = 1_000_000
MAX_GRASPS = 64      # [grasp].candidates and [grasp].library_size
MAX_ATTEMPTS = 20    # [grasp].attempts


class JobError(InputError):  # noqa: N818 (named like SpecError)
    """An invalid job file; the message names the file and the key (``[scene].clutter``)."""


@dataclass
class Job:
    path: str
    name: str
    frames: int
    seed: int
    render: dict
    settings: SceneSettings
    splits: dict
    test_categories: tuple = ()
    raw: dict = field(default_factory=dict)

    # -- per-frame derivations (pure functions of the job seed and the frame index) ------------
    def frame_seed(self, i: int) -> int:
        """The frame's scene seed, derived from (job seed, frame index) only."""
        return int(np.random.SeedSequence([self.seed, int(i)]).generate_state(1, np.uint32)[0])

    def frame_id(self, i: int) -> str:
        return f"{int(i):06d}"

    def frame_split(self, i: int) -> str:
        u = np.random.default_rng(np.random.SeedSequence([self.seed, int(i), 0x5117])).random()
        acc = 0.0
        for s in SPLITS:
            acc += self.splits[s]
            if u < acc:
                return s
        return [s for s in SPLITS if self.splits[s] > 0][-1]

    def frame_settings(self, split: str):
        """Scene settings for a frame of ``split``: with ``test_categories``, test frames sample
        only those categories and the other splits never do."""
        from dataclasses import replace

        st = self.settings
        if not self.test_categories:
            return st
        if split == "test":
            return replace(st, categories=tuple(self.test_categories), mesh_files=())
        return replace(st, categories=tuple(c for c in st.categories if c not in self.test_categories))


def _err(path, key, msg):
    return JobError(f"{path}: {key}: {msg}" if path else f"{key}: {msg}")


def _check_type(path, key, v, kind):
    def isnum(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if kind is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise _err(path, key, f"expected an integer, got {v!r}")
        return v
    if kind is float:
        if not isnum(v) or not math.isfinite(v):
            raise _err(path, key, f"expected a number, got {v!r}")
        return float(v)
    if kind is bool:
        if not isinstance(v, bool):
            raise _err(path, key, f"expected true or false, got {v!r}")
        return v
    if kind is str:
        if not isinstance(v, str):
            raise _err(path, key, f"expected a string, got {v!r}")
        return v
    if kind == "strlist":
        if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
            raise _err(path, key, f"expected a list of strings, got {v!r}")
        return tuple(v)
    if kind == "range":
        if not (isinstance(v, list) and len(v) == 2 and all(isnum(x) and math.isfinite(x) for x in v)):
            raise _err(path, key, f"expected [min, max] numbers, got {v!r}")
        if v[0] > v[1]:
            raise _err(path, key, f"min > max in {v!r}")
        return (float(v[0]), float(v[1]))
    if kind == "pool":
        if v == "auto" or (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
            return v
        raise _err(path, key, f"expected \"auto\" or an integer >= 0, got {v!r}")
    if kind == "intrange":
        if isinstance(v, int) and not isinstance(v, bool):
            v = [v, v]
        if isinstance(v, str):  # "0..3"
            try:
                v = parse_int_range(v, f"{path}: {key}")
            except InputError as e:
                raise JobError(str(e)) from None
        if not (isinstance(v, (list, tuple)) and len(v) == 2
                and all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
            raise _err(path, key, f"expected an integer or [min, max] integers, got {v!r}")
        if v[0] < 0 or v[0] > v[1]:
            raise _err(path, key, f"need 0 <= min <= max, got {list(v)}")
        return (int(v[0]), int(v[1]))
    raise AssertionError(kind)


def _check_mesh_size(path, rel: str, mesh_path: str, units: str) -> None:
    """Refuse a mesh file whose longest side (in ``units``) lies outside the sizes ``hoi grasp``
    accepts (hoi_core.objects.io.GRASPABLE_SIZE_M): a mesh in the wrong unit would otherwise be
    planned as a 1e6 m object. A file that cannot be read is left to the planner, which skips it for
    another source of the frame and counts it (docs/jobs.md)."""
    from hoi_core.objects import io as oio

    try:
        v, f = oio.read_arrays(mesh_path)
    except InputError:
        return
    v = v[np.unique(f)]
    longest = float((v.max(0) - v.min(0)).max()) * oio.UNITS[units]
    msg = oio.graspable_size_error(
        longest, f"{rel!r} with mesh_units = {units!r}",
        hint="wrong [objects].mesh_units? or rescale it with [objects].mesh_scale_to")
    if msg:
        raise _err(path, "[objects].meshes", msg)


def parse_int_range(text: str, what: str = "range") -> tuple[int, int]:
    """``"3"`` → (3, 3); ``"0..3"`` → (0, 3) (inclusive)."""
    s = str(text).strip()
    try:
        if ".." in s:
            a, b = s.split("..", 1)
            lo, hi = int(a), int(b)
        else:
            lo = hi = int(s)
    except ValueError:
        raise InputError(f"{what}: expected N or MIN..MAX (integers), got {text!r}") from None
    if lo < 0 or hi < lo:
        raise InputError(f"{what}: need 0 <= MIN <= MAX, got {text!r}")
    return lo, hi


def expand_categories(path, key, names) -> tuple:
    """Category names and groups (obman, unseen, all) → category tuple; errors name ``key``."""
    from hoi_core.objects import CATEGORIES, OBMAN_CATEGORIES, UNSEEN_CATEGORIES

    groups = {"obman": OBMAN_CATEGORIES, "unseen": UNSEEN_CATEGORIES, "all": CATEGORIES}
    out = []
    for n in names:
        if n in groups:
            out += [c for c in groups[n] if c not in out]
        elif n in CATEGORIES:
            if n not in out:
                out.append(n)
        else:
            raise _err(path, key, f"unknown category {n!r}; categories: {', '.join(CATEGORIES)}; "
                                  "groups: obman, unseen, all")
    return tuple(out)


#: ``pool = "auto"``: about this many frames per pool object (each object's grasp library then
#: serves ~4 frames), and at least :data:`POOL_MIN` objects per category.
POOL_FRAMES_PER_OBJECT = 4
POOL_MIN = 8


def auto_pool(frames: int, n_sources: int) -> int:
    """Objects per category of ``pool = "auto"``: max(8, ceil(frames / (4 x sources)))."""
    return max(POOL_MIN, math.ceil(frames / (POOL_FRAMES_PER_OBJECT * max(n_sources, 1))))


def parse_job(raw: dict, path: str = "<job>") -> Job:
    """Validate a parsed TOML document; every error names ``path`` and the key."""
    from hoi_core.scene.sample import MAX_CLUTTER, RIGS, SceneSettings

    if not isinstance(raw, dict):
        raise _err(path, "<file>", "not a TOML table")
    for sect in raw:
        if sect not in _SCHEMA:
            raise _err(path, f"[{sect}]", f"unknown section (allowed: {', '.join(_SCHEMA)})")
    vals: dict = {}
    for sect, keys in _SCHEMA.items():
        table = raw.get(sect, {})
        if not isinstance(table, dict):
            raise _err(path, f"[{sect}]", "must be a table")
        for k in table:
            if k not in keys:
                raise _err(path, f"[{sect}].{k}", f"unknown key (allowed: {', '.join(keys)})")
        for k in _REQUIRED.get(sect, ()):
            if k not in table:
                raise _err(path, f"[{sect}].{k}", "missing required key")
        vals[sect] = {k: _check_type(path, f"[{sect}].{k}", v, keys[k]) for k, v in table.items()}

    j, r, s, o, sp, g, h = (vals[k] for k in ("job", "render", "scene", "objects", "splits", "grasp", "hand"))

    def positive(sect, key, value, lo=1, hi=None):
        if value < lo:
            raise _err(path, f"[{sect}].{key}", f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            raise _err(path, f"[{sect}].{key}", f"must lie in [{lo}, {hi}], got {value}")
        return value

    frames = positive("job", "frames", j["frames"], 1, MAX_FRAMES)
    if j["seed"] < 0:
        raise _err(path, "[job].seed", f"must be >= 0, got {j['seed']}")
    width = positive("render", "width", r.get("width", 256), 8)
    height = positive("render", "height", r.get("height", 256), 8)
    if max(width, height) > 8192:
        raise _err(path, "[render].width/height", f"at most 8192 pixels, got {width}x{height}")
    samples = positive("render", "samples", r.get("samples", 16))
    device = r.get("device", "auto")
    if device not in ("auto", "cpu", "gpu"):
        raise _err(path, "[render].device", f"must be auto, cpu or gpu, got {device!r}")
    threads = r.get("threads", 0)
    if threads < 0:
        raise _err(path, "[render].threads", f"must be >= 0, got {threads}")
    render = {"width": width, "height": height, "samples": samples,
              "denoise": r.get("denoise", True), "device": device, "threads": threads}

    rig = s.get("rig", "dexycb")
    if rig not in RIGS:
        raise _err(path, "[scene].rig", f"must be one of {', '.join(RIGS)}, got {rig!r}")
    views = positive("scene", "views", s.get("views", 8 if rig == "dexycb" else 1))
    if views > 64:
        raise _err(path, "[scene].views", f"at most 64 views per frame, got {views}")
    side = s.get("side", "right")
    if side not in ("right", "left", "random"):
        raise _err(path, "[scene].side", f"must be right, left or random, got {side!r}")
    for key in ("held_prob", "world_image_prob"):
        if key in s and not 0.0 <= s[key] <= 1.0:
            raise _err(path, f"[scene].{key}", f"a probability in [0, 1], got {s[key]}")
    dist = s.get("distance", (0.5, 1.2) if rig == "dexycb" else (0.35, 0.6))
    if dist[0] <= 0.05 or dist[1] > 20:
        raise _err(path, "[scene].distance", f"camera distances must lie in (0.05, 20] m, got {list(dist)}")
    hfov = s.get("hfov_deg", (40.0, 70.0))
    if hfov[0] < 5 or hfov[1] > 150:
        raise _err(path, "[scene].hfov_deg", f"must lie in [5, 150] degrees, got {list(hfov)}")
    clutter = s.get("clutter", (0, 0))
    if clutter[1] > MAX_CLUTTER:
        raise _err(path, "[scene].clutter", f"at most {MAX_CLUTTER} distractors per frame (allowed range "
                                            f"[0, {MAX_CLUTTER}]), got {list(clutter)}")
    lift = s.get("lift", (0.03, 0.15))
    if lift[0] < 0:
        raise _err(path, "[scene].lift", f"must be >= 0, got {list(lift)}")

    base = os.path.dirname(os.path.abspath(path)) if path and not path.startswith("<") else os.getcwd()
    cats = expand_categories(path, "[objects].categories", o.get("categories", ("obman",)))
    meshes = []
    for m in o.get("meshes", ()):
        p = m if os.path.isabs(m) else os.path.normpath(os.path.join(base, m))
        if not os.path.isfile(p):
            raise _err(path, "[objects].meshes", f"mesh file not found: {m!r} (resolved to {p})")
        meshes.append(p)
    if not cats and not meshes:
        raise _err(path, "[objects]", "no object sources: give categories and/or meshes")
    units = o.get("mesh_units", "m")
    from hoi_core.objects import io as oio

    if units not in oio.UNITS:
        raise _err(path, "[objects].mesh_units", f"must be one of {', '.join(oio.UNITS)}, got {units!r}")
    scale_to = o.get("mesh_scale_to")
    lo_m, hi_m = oio.GRASPABLE_SIZE_M
    if scale_to is not None and not lo_m <= scale_to <= hi_m:
        raise _err(path, "[objects].mesh_scale_to", f"must lie in [{lo_m:g}, {hi_m:g}] m (the objects a hand "
                                                    f"grasps, as in `hoi grasp`), got {scale_to}")
    if scale_to is None:
        for rel, p in zip(o.get("meshes", ()), meshes):
            _check_mesh_size(path, rel, p, units)
    dcats = expand_categories(path, "[objects].distractors", o.get("distractors", ("all",)))
    if not dcats and s.get("clutter", (0, 0))[1] > 0:
        raise _err(path, "[objects].distractors", "clutter > 0 needs at least one distractor category")

    fr = {k: sp.get(k, d) for k, d in (("train", 0.8), ("val", 0.1), ("test", 0.1))}
    for k, v in fr.items():
        if v < 0:
            raise _err(path, f"[splits].{k}", f"must be >= 0, got {v}")
    if abs(sum(fr.values()) - 1.0) > 1e-6:
        raise _err(path, "[splits]", f"train + val + test must be 1, got {sum(fr.values()):g}")
    test_cats = expand_categories(path, "[splits].test_categories", sp.get("test_categories", ()))
    if test_cats:
        # held-out categories need not appear in [objects].categories: test frames use them
        if fr["train"] + fr["val"] > 0 and not ([c for c in cats if c not in test_cats] or meshes):
            raise _err(path, "[splits].test_categories",
                       "holds out every category of [objects].categories: nothing left for train/val")

    candidates = positive("grasp", "candidates", g.get("candidates", 4), 1, MAX_GRASPS)
    attempts = positive("grasp", "attempts", g.get("attempts", 3), 1, MAX_ATTEMPTS)
    library_size = positive("grasp", "library_size", g.get("library_size", 4), 1, MAX_GRASPS)
    jitter = g.get("jitter", 1.0)
    if not 0.0 <= jitter <= 4.0:
        raise _err(path, "[grasp].jitter", f"must lie in [0, 4], got {jitter}")
    pool = o.get("pool", "auto")
    if pool == "auto":
        pool = auto_pool(frames, len(set(cats) | set(test_cats)) + len(meshes))
    mano = None
    if "mano" in h:
        from hoi_core.hand.mano import ManoFiles

        mp = h["mano"] if os.path.isabs(os.path.expanduser(h["mano"])) else os.path.join(base, h["mano"])
        try:
            mf = ManoFiles(mp, what=f"{path}: [hand].mano")
            for sd in (("right", "left") if side == "random" else (side,)):
                mf.arrays(sd)           # the file(s) the frames need load now, not after planning began
        except InputError as e:
            raise JobError(str(e) if str(e).startswith(path) else f"{path}: [hand].mano: {e}") from None
        mano = str(os.path.abspath(os.path.expanduser(mp)))
    try:
        settings = SceneSettings(
            views=views, width=width, height=height, rig=rig, distance=dist, hfov_deg=hfov,
            clutter=clutter, categories=cats, mesh_files=tuple(meshes),
            mesh_units=units, mesh_scale_to=scale_to,
            distractor_categories=dcats, side=side, held_prob=s.get("held_prob", 0.5), lift=lift,
            table=s.get("table", True), world_image_prob=s.get("world_image_prob", 0.3),
            samples=samples, denoise=render["denoise"], grasp_fast=g.get("fast", True),
            grasp_candidates=candidates, grasp_require_goals=g.get("require_goals", False),
            attempts=attempts, object_pool=pool, pool_seed=j["seed"], grasp_library=g.get("library", True),
            grasp_library_size=library_size, grasp_jitter=jitter, mano=mano)
    except InputError as e:
        raise JobError(f"{path}: {e}") from None
    return Job(path=path, name=j.get("name", os.path.splitext(os.path.basename(path))[0]),
               frames=frames, seed=j["seed"], render=render, settings=settings, splits=fr,
               test_categories=test_cats, raw=raw)


def load_job(path) -> Job:
    """Read and validate a job TOML file."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise JobError(f"{path}: job file not found") from None
    except OSError as e:
        raise JobError(f"{path}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise JobError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise JobError(f"{path}: not valid TOML: not UTF-8 text (byte {e.start})") from None
    except RecursionError:
        raise JobError(f"{path}: not valid TOML: nested too deeply") from None
    return parse_job(raw, path)
