"""Seeded scene sampling: camera rigs, lights, materials, backgrounds, table, clutter, and the
composition of one hand-object frame into a :mod:`SceneSpec <hoi_core.scene.spec>`.

Every sampler takes a ``numpy.random.Generator``; :func:`compose_scene` takes an int seed and
splits it into independent streams (object, grasp, placement, rig, lights, materials, clutter), so
changing e.g. the clutter count never moves the cameras of the same seed.

World frame ``w``: metres, +z up; the table top is the plane z = 0 (frame ``t`` = ``w`` up to a yaw)
centred on the origin. Cameras follow the OpenCV convention (``cTw``). See docs/scene-spec.md.
"""
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, fields

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.scene import spec as S

RIGS = ("dexycb", "obman")
#: Most distractors per frame (job ``[scene].clutter``, ``hoi scene sample --clutter``): a table
#: holds far fewer around the hand (the rest are counted as unplaced), and each one costs planning
#: time; instance ids (uint8) would allow 251.
MAX_CLUTTER = 32

# --------------------------------------------------------------------------------------------
# small numpy geometry


def _rotvec_to_matrix(r) -> np.ndarray:
    r = np.asarray(r, np.float64)
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx


def _matrix_to_rotvec(R) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_rotvec()


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _apply(T, pts) -> np.ndarray:
    T = np.asarray(T, np.float64)
    return np.asarray(pts, np.float64) @ T[:3, :3].T + T[:3, 3]


def _inv(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    return _rigid(R.T, -R.T @ t)


def look_at_cTw(eye, target, roll_deg: float = 0.0) -> np.ndarray:
    """OpenCV ``cTw`` of a camera at ``eye`` looking at ``target`` with world +z up in the image,
    then rolled by ``roll_deg`` about its optical axis."""
    cTw = np.asarray(S.look_at_cTw([float(x) for x in eye], [float(x) for x in target]), np.float64)
    if roll_deg:
        cTw = _rigid(_rot_z(math.radians(roll_deg)), np.zeros(3)) @ cTw
    return cTw


def light_wTl(position, target) -> np.ndarray:
    """Pose of a light at ``position`` whose −z axis points at ``target`` (Blender lights)."""
    p, t = np.asarray(position, np.float64), np.asarray(target, np.float64)
    z = p - t
    z /= np.linalg.norm(z)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return _rigid(np.stack([x, y, z], 1), p)


# --------------------------------------------------------------------------------------------
# camera rigs


def sample_rig(rng: np.random.Generator, wrist, hand_center=None, kind: str = "dexycb",
               n_views: int = 8, width: int = 256, height: int = 256,
               distance=(0.5, 1.2), hfov_deg=(40.0, 70.0), table_z: float | None = 0.0,
               min_height_above_table: float = 0.15) -> list[dict]:
    """Sample a camera rig (list of SceneSpec camera dicts).

    ``dexycb``: ``n_views`` cameras spread in azimuth around the hand (even spacing with jitter),
    ``distance`` metres from the wrist, elevation mostly in the upper hemisphere (a few slightly
    below the wrist but never below ``table_z + min_height_above_table``), each looking at a point
    of the wrist region (the wrist moved up to 35% toward the hand centre, plus ±1.5 cm jitter), a
    few degrees of roll, horizontal FOV drawn from ``hfov_deg``, principal point near the centre.

    ``obman``: ``n_views`` (usually 1) cameras close to the hand (default 0.35–0.6 m when
    ``distance`` is left at the DexYCB default), looking at the hand centre from a random
    direction of the upper hemisphere.
    """
    if kind not in RIGS:
        raise InputError(f"rig: unknown kind {kind!r}; one of {', '.join(RIGS)}")
    if n_views < 1:
        raise InputError(f"rig: views must be >= 1, got {n_views}")
    wrist = np.asarray(wrist, np.float64)
    hc = wrist if hand_center is None else np.asarray(hand_center, np.float64)
    d_lo, d_hi = (float(distance[0]), float(distance[1]))
    f_lo, f_hi = (float(hfov_deg[0]), float(hfov_deg[1]))
    if kind == "obman" and (d_lo, d_hi) == (0.5, 1.2):
        d_lo, d_hi = 0.35, 0.6
    cams = []
    base = rng.uniform(0.0, 2 * math.pi)
    for i in range(n_views):
        d = rng.uniform(d_lo, d_hi)
        if kind == "dexycb":
            az = base + 2 * math.pi * (i + rng.uniform(-0.3, 0.3)) / n_views
            el = math.radians(rng.uniform(-8.0, 5.0) if rng.random() < 0.15 else rng.uniform(8.0, 70.0))
            centre = wrist
        else:
            az = rng.uniform(0.0, 2 * math.pi)
            el = math.radians(rng.uniform(0.0, 80.0))
            centre = hc
        if table_z is not None:  # never below the table: raise the elevation if needed
            s_min = (table_z + min_height_above_table - centre[2]) / d
            if s_min > 0.999:
                raise HoiError(f"rig: the hand is {centre[2] - table_z:.2f} m above the table; "
                               f"a camera at {d:.2f} m cannot clear it")
            el = max(el, math.asin(max(-1.0, s_min)) + 1e-3)
        direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        eye = centre + d * direction
        if kind == "dexycb":
            target = wrist + rng.uniform(0.0, 0.35) * (hc - wrist) + rng.uniform(-0.015, 0.015, 3)
            roll = rng.uniform(-6.0, 6.0)
        else:
            target = hc + rng.uniform(-0.01, 0.01, 3)
            roll = rng.uniform(-10.0, 10.0)
        hfov = rng.uniform(f_lo, f_hi)
        K = np.asarray(S.intrinsics(width, height, hfov))
        K[0, 2] += rng.normal(0.0, 0.005 * width)
        K[1, 2] += rng.normal(0.0, 0.005 * height)
        cams.append({"name": f"cam{i:02d}", "width": int(width), "height": int(height),
                     "K": K.tolist(), "cTw": look_at_cTw(eye, target, roll).tolist()})
    return cams


# --------------------------------------------------------------------------------------------
# materials, lights, world

# Skin tones (sRGB, from very light to very dark; approximate reflectance colours across the
# Fitzpatrick range). Sampled by interpolating between neighbours, then converted to linear RGB.
SKIN_TONES_SRGB = (
    (0.96, 0.84, 0.76), (0.92, 0.75, 0.64), (0.85, 0.65, 0.52), (0.76, 0.56, 0.42),
    (0.65, 0.46, 0.33), (0.53, 0.36, 0.25), (0.40, 0.26, 0.18), (0.28, 0.18, 0.12),
)
OBJECT_IMAGES = ("coffee", "astronaut", "brick", "grass", "gravel", "chelsea", "rocket",
                 "colorwheel", "immunohistochemistry", "hubble_deep_field", "coins", "moon")
TABLE_IMAGES = ("brick", "grass", "gravel", "coffee", "moon", "page", "coins")
WORLD_IMAGES = ("coffee", "astronaut", "chelsea", "rocket", "hubble_deep_field", "retina")


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    """The inverse of :func:`srgb_to_linear` (IEC 61966-2-1), values clipped to [0, 1] first."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def _c3(c) -> list[float]:
    return [float(x) for x in np.clip(np.asarray(c, np.float64), 0.0, 1.0)]


def skin_material(rng: np.random.Generator) -> dict:
    """A skin material: a tone drawn across :data:`SKIN_TONES_SRGB`, a subtle noise texture."""
    tones = np.asarray(SKIN_TONES_SRGB)
    t = rng.uniform(0.0, len(tones) - 1)
    i = min(int(t), len(tones) - 2)
    srgb = tones[i] * (1 - (t - i)) + tones[i + 1] * (t - i)
    srgb = srgb * rng.uniform(0.95, 1.05) + rng.normal(0.0, 0.01, 3)
    base = srgb_to_linear(np.clip(srgb, 0, 1))
    return {"base_color": _c3(base), "roughness": float(rng.uniform(0.45, 0.7)), "metallic": 0.0,
            "texture": {"kind": "noise", "scale": float(rng.uniform(20.0, 80.0)),
                        "color2": _c3(base * rng.uniform(0.8, 0.92))}}


def _random_color(rng, sat=(0.2, 0.9), val=(0.15, 0.95)) -> np.ndarray:
    import colorsys

    h, s, v = rng.uniform(0, 1), rng.uniform(*sat), rng.uniform(*val)
    return srgb_to_linear(colorsys.hsv_to_rgb(h, s, v))


def object_material(rng: np.random.Generator, images=OBJECT_IMAGES) -> dict:
    """An object material: a random colour, sometimes metallic, with no texture or a checker,
    noise, wave or scikit-image picture texture."""
    base = _random_color(rng)
    metallic = float(rng.uniform(0.6, 1.0)) if rng.random() < 0.15 else 0.0
    kind = rng.choice(["none", "checker", "noise", "wave", "image"], p=[0.25, 0.15, 0.15, 0.15, 0.3])
    tex = None
    if kind != "none":
        tex = {"kind": str(kind), "scale": float(rng.uniform(2.0, 12.0) if kind != "image" else rng.uniform(1.0, 3.0)),
               "color2": _c3(_random_color(rng))}
        if kind == "image":
            tex["image"] = f"skimage:{rng.choice(images)}"
    return {"base_color": _c3(base), "roughness": float(rng.uniform(0.15, 0.85)),
            "metallic": metallic, "texture": tex}


def table_material(rng: np.random.Generator) -> dict:
    """A table top: a picture (brick, grass, gravel, ...) or a checker/noise/wave pattern."""
    base = srgb_to_linear(np.clip(np.array([0.55, 0.42, 0.3]) * rng.uniform(0.5, 1.4) + rng.normal(0, 0.05, 3), 0, 1))
    kind = str(rng.choice(["image", "checker", "noise", "wave"], p=[0.55, 0.15, 0.15, 0.15]))
    tex = {"kind": kind, "scale": float(rng.uniform(1.0, 4.0) if kind == "image" else rng.uniform(4.0, 20.0)),
           "color2": _c3(_random_color(rng, (0.0, 0.5), (0.1, 0.8)))}
    if kind == "image":
        tex["image"] = f"skimage:{rng.choice(TABLE_IMAGES)}"
    return {"base_color": _c3(base), "roughness": float(rng.uniform(0.4, 0.95)), "metallic": 0.0,
            "texture": tex}


def sample_lights(rng: np.random.Generator, target, n: int | None = None) -> list[dict]:
    """1–3 lights above the scene (AREA mostly, POINT, sometimes SPOT/SUN) aimed at ``target``;
    energies in Blender units (W for AREA/POINT/SPOT, W/m² for SUN) chosen so that together they
    give 1.5–5 W/m² at the target; colours near white."""
    target = np.asarray(target, np.float64)
    n = int(rng.integers(1, 4)) if n is None else int(n)
    lights = []
    for i in range(n):
        kind = "AREA" if i == 0 else str(rng.choice(["AREA", "POINT", "SPOT", "SUN"], p=[0.4, 0.35, 0.15, 0.1]))
        az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(30.0, 85.0))
        r = rng.uniform(0.8, 2.0)
        pos = target + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        temp = rng.uniform(-1.0, 1.0)  # warm (<0) to cool (>0) tint
        color = np.array([1.0, 1.0 - 0.04 * abs(temp), 1.0]) + 0.12 * temp * np.array([-1.0, 0.0, 1.0])
        color = color / color.max()
        # power from a target irradiance E (W/m², ~1.5-5 is indoor-bright in Cycles) at the hand:
        # area light (one-sided Lambertian) E = P / (pi r^2); point/spot E = P / (4 pi r^2)
        e = rng.uniform(1.5, 5.0) / n
        energy = {"AREA": e * math.pi * r * r, "POINT": e * 4 * math.pi * r * r,
                  "SPOT": e * 4 * math.pi * r * r, "SUN": e}[kind]
        size = {"AREA": rng.uniform(0.3, 1.2), "POINT": rng.uniform(0.02, 0.2),
                "SPOT": rng.uniform(0.02, 0.15), "SUN": rng.uniform(0.5, 5.0)}[kind]
        lights.append({"type": kind, "wTl": light_wTl(pos, target).tolist(), "energy": float(energy),
                       "color": _c3(color), "size": float(size)})
    return lights


def sample_world(rng: np.random.Generator, image_prob: float = 0.3) -> dict:
    """Background: a grey-ish colour (sometimes tinted) or a scikit-image picture."""
    grey = rng.uniform(0.05, 0.6)
    color = srgb_to_linear(np.clip(grey + rng.normal(0.0, 0.05, 3), 0, 1))
    image = f"skimage:{rng.choice(WORLD_IMAGES)}" if rng.random() < image_prob else None
    return {"color": _c3(color), "strength": float(rng.uniform(0.2, 0.8)), "image": image}


# --------------------------------------------------------------------------------------------
# meshes, UVs and clutter


def cylindrical_uv(vertices) -> np.ndarray:
    """Per-vertex UVs by a cylindrical projection about the vertical axis of the bounding box
    (u: angle, v: height); a simple, deterministic mapping for image textures."""
    v = np.asarray(vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    c = (lo + hi) / 2
    u = (np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]) / (2 * math.pi)) + 0.5
    h = max(hi[2] - lo[2], 1e-9)
    w = (v[:, 2] - lo[2]) / h
    return np.stack([u, w], 1).astype(np.float32)


def xy_disc(points) -> tuple[np.ndarray, float]:
    """Bounding disc (centre of the x-y bounding box, radius) of points projected on the table."""
    p = np.asarray(points, np.float64)[:, :2]
    c = (p.min(0) + p.max(0)) / 2
    return c, float(np.linalg.norm(p - c, axis=1).max())


def place_distractors(rng: np.random.Generator, n: int, categories, keepout: list[tuple[np.ndarray, float]],
                      table_size=(1.2, 1.2), table_z: float = 0.0, margin: float = 0.02,
                      ring: float = 0.35, tries: int = 40) -> tuple[list[tuple], int]:
    """Sample ``n`` distractor objects standing on the table (their frame rests on z = 0) with a
    random yaw, at positions whose bounding discs overlap neither the ``keepout`` discs (the
    hand-object pair) nor each other and stay on the table. Returns ([(ObjectMesh, wTo)], number
    that could not be placed)."""
    from hoi_core.objects import sample_object

    placed, discs, missed = [], list(keepout), 0
    half = np.asarray(table_size, np.float64) / 2
    centre = keepout[0][0] if keepout else np.zeros(2)
    for _ in range(int(n)):
        cat = str(rng.choice(list(categories)))
        obj = sample_object(cat, rng)
        yaw = rng.uniform(0, 2 * math.pi)
        R = _rot_z(yaw)
        c_o, r_o = xy_disc(obj.vertices @ R.T)
        ok = False
        for _t in range(tries):
            rmin = max(r for _, r in keepout[:1]) + r_o + margin if keepout else r_o
            dist = rng.uniform(rmin, rmin + ring)
            ang = rng.uniform(0, 2 * math.pi)
            p = centre + dist * np.array([math.cos(ang), math.sin(ang)])
            if np.any(np.abs(p) + r_o > half):
                continue
            if all(np.linalg.norm(p - c) >= r + r_o + margin for c, r in discs):
                ok = True
                break
        if not ok:
            missed += 1
            continue
        t = np.array([p[0] - c_o[0], p[1] - c_o[1], table_z])
        placed.append((obj, _rigid(R, t)))
        discs.append((p, r_o))
    return placed, missed


# --------------------------------------------------------------------------------------------
# scene composition


@dataclass
class SceneSettings:
    """What :func:`compose_scene` samples (a job file's ``[scene]`` table maps onto it)."""

    views: int = 8
    width: int = 256
    height: int = 256
    rig: str = "dexycb"
    distance: tuple = (0.5, 1.2)
    hfov_deg: tuple = (40.0, 70.0)
    clutter: tuple = (0, 0)  # (min, max) distractors, inclusive
    categories: tuple = ("bottle", "bowl", "can", "jar", "knife", "cellphone", "camera", "remote_control")
    mesh_files: tuple = ()
    mesh_units: str = "m"  # length unit of the mesh files
    mesh_scale_to: float | None = None  # rescale mesh files so the longest side is this (m)
    distractor_categories: tuple | None = None  # None: every procedural category
    side: str = "right"  # right | left | random
    held_prob: float = 0.5  # probability that the object is lifted off the table
    lift: tuple = (0.03, 0.15)  # metres between the table and the lowest point when held
    table: bool = True
    table_size: tuple = (1.2, 1.6)  # (min, max) side in metres
    world_image_prob: float = 0.3
    samples: int = 16
    denoise: bool = True
    grasp_fast: bool = True
    grasp_candidates: int = 4
    grasp_require_goals: bool = False  # only grasps meeting every quality goal (else a relaxed gate)
    attempts: int = 3  # objects tried before giving up on a frame
    object_pool: int = 0  # procedural objects per category drawn once per job (0: a new one per frame)
    pool_seed: int = 0  # seed of the object pool (a job's seed)
    grasp_library: bool = False  # grasps from per-object libraries (hoi_core.grasp.library)
    grasp_library_size: int = 4  # grasps synthesised per object into its library
    grasp_jitter: float = 1.0  # per-frame perturbation of a library grasp (x library.JITTER; 0: none)
    mano: str | None = None  # the user's MANO file or folder ([hand].mano): grasps, renders and labels
                             # use MANO's hand; None: the built-in hand

    def __post_init__(self):
        if self.rig not in RIGS:
            raise InputError(f"rig: unknown kind {self.rig!r}; one of {', '.join(RIGS)}")
        if self.side not in ("right", "left", "random"):
            raise InputError(f"side: must be right, left or random, got {self.side!r}")
        c = self.clutter
        c = (int(c), int(c)) if isinstance(c, (int, np.integer)) else (int(c[0]), int(c[1]))
        if c[0] < 0 or c[1] < c[0]:
            raise InputError(f"clutter: need 0 <= min <= max, got {c}")
        if c[1] > MAX_CLUTTER:
            raise InputError(f"clutter: at most {MAX_CLUTTER} distractors per frame, got {c[1]}")
        self.clutter = c
        if not self.categories and not self.mesh_files:
            raise InputError("objects: no procedural categories and no mesh files to sample from")
        if self.object_pool < 0:
            raise InputError(f"objects: pool must be >= 0, got {self.object_pool}")
        if self.grasp_library_size < 1:
            raise InputError(f"grasp: library_size must be >= 1, got {self.grasp_library_size}")
        if not 0.0 <= self.grasp_jitter <= 4.0:
            raise InputError(f"grasp: jitter must lie in [0, 4], got {self.grasp_jitter}")

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


class SceneError(HoiError):
    """A frame could not be composed (no usable grasp, the hand cannot clear the table, ...)."""


def _split_rngs(seed: int, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]


_MESH_CACHE: dict = {}


@functools.lru_cache(maxsize=256)
def pool_object(category: str, pool_seed: int, k: int):
    """Object ``k`` of the per-job pool of ``category``: a pure function of (pool seed, category,
    k), whatever the pool size, frame, shard or process."""
    from hoi_core.objects import CATEGORIES, sample_object

    ss = np.random.SeedSequence([int(pool_seed), 0x9001, CATEGORIES.index(category), int(k)])
    return sample_object(category, np.random.default_rng(ss))


def _load_source(source: str, rng: np.random.Generator, settings: "SceneSettings"):
    """(ObjectMesh, pool index or None) from a procedural category name or a mesh file path.

    A category gives a new object drawn from ``rng`` or, with ``settings.object_pool`` > 0, one of
    the category's pool objects (:func:`pool_object`) chosen by ``rng``. A mesh file is loaded
    once per process, repaired to a closed surface and rests on z = 0 like procedural objects; a
    file that cannot be loaded or repaired, or whose longest side lies outside the sizes a hand
    grasps (hoi_core.objects.io.GRASPABLE_SIZE_M: a wrong ``mesh_units``), raises the same
    InputError every time (the failure is kept too, so it is not repaired again)."""
    from hoi_core.objects import CATEGORIES, sample_object

    if source in CATEGORIES:
        if settings.object_pool > 0:
            k = int(rng.integers(settings.object_pool))
            return pool_object(source, int(settings.pool_seed), k), k
        return sample_object(source, rng), None
    from hoi_core.objects import io as oio

    key = (os.path.abspath(source), settings.mesh_units, settings.mesh_scale_to)
    if key not in _MESH_CACHE:
        try:
            obj = oio.load_mesh(source, units=settings.mesh_units, center="ground",
                                scale_to=settings.mesh_scale_to)
            msg = oio.graspable_size_error(float(obj.extents.max()), f"{source} (mesh_units {settings.mesh_units!r})",
                                           hint="wrong [objects].mesh_units? or rescale it with [objects].mesh_scale_to")
            if msg:
                raise InputError(msg)
            _MESH_CACHE[key] = obj
        except InputError as e:
            _MESH_CACHE[key] = e
    got = _MESH_CACHE[key]
    if isinstance(got, InputError):
        raise InputError(str(got))
    return got, None


_HAND_CACHE: dict = {}


def _hand_model(side: str, mano: str | None = None):
    """The built-in hand, or MANO's from the user's file(s) ``mano`` (cached per side and file)."""
    from hoi_core.hand import HandModel

    key = (side, mano)
    if key not in _HAND_CACHE:
        if mano is None:
            m = HandModel.builtin(side=side)
        else:
            from hoi_core.hand.mano import ManoFiles

            m = HandModel(ManoFiles(mano, what="[hand].mano").arrays(side), name="mano")
        m.eval()
        _HAND_CACHE[key] = m
    return _HAND_CACHE[key]


#: The least a grasp must achieve to be used when ``require_goals`` is off: touching the object
#: (min distance <= 5 mm) with at least 2 contact regions and at most 5 mm penetration.
RELAXED_GRASP_GATE = {"max_penetration_mm": 5.0, "n_contact_regions": 2, "min_distance_mm": 5.0}


def grasp_acceptable(q: dict, require_goals: bool) -> bool:
    """Whether a grasp with quality ``q`` may be used in a scene."""
    if require_goals:
        return bool(q.get("passes_goals", False))
    g = RELAXED_GRASP_GATE
    try:
        return (q["max_penetration_mm"] <= g["max_penetration_mm"]
                and q["n_contact_regions"] >= g["n_contact_regions"]
                and q["min_distance_mm"] <= g["min_distance_mm"])
    except KeyError:
        return False


_LIBRARY = None


def default_library():
    """The process's in-memory grasp library (used when compose_scene gets none)."""
    global _LIBRARY
    if _LIBRARY is None:
        from hoi_core.grasp.library import GraspLibrary

        _LIBRARY = GraspLibrary(None)
    return _LIBRARY


def _library_grasp(obj, side: str, rng: np.random.Generator, settings: "SceneSettings", library):
    """A grasp of ``obj`` from its library entry (synthesised once per object, see
    :mod:`hoi_core.grasp.library`): one of the entry's grasps passing the quality goals, drawn by
    ``rng`` (else, unless ``require_goals``, one passing :data:`RELAXED_GRASP_GATE`), perturbed
    and re-checked (:func:`hoi_core.grasp.library.perturb`). A dict of hand parameters (object
    frame), ``quality``, ``rank`` and ``library`` (what was used), or ``None`` when none is usable —
    with the quality of the best rejected grasp (``{}`` when one was used): ``(grasp, rejected)``."""
    from hoi_core.grasp.library import LibrarySettings, perturb

    model = _hand_model(side, settings.mano)
    entry = library.get(obj, model, LibrarySettings(settings.grasp_library_size, settings.grasp_fast))
    qs = entry.qualities
    usable, tier = [k for k, q in enumerate(qs) if q.get("passes_goals")], "goals"
    if not usable and not settings.grasp_require_goals:
        usable, tier = [k for k, q in enumerate(qs) if grasp_acceptable(q, False)], "relaxed"
    if not usable:
        return None, (dict(qs[0]) if qs else {})
    k = usable[int(rng.integers(len(usable)))]
    if tier == "goals":
        accept = lambda q: bool(q.get("passes_goals"))  # noqa: E731
    else:
        accept = lambda q: grasp_acceptable(q, False)  # noqa: E731
    params, q, info = perturb(entry, k, obj, model, library.hand(model), rng, settings.grasp_jitter, accept)
    return {**params, "quality": q, "rank": int(k),
            "library": {"key": entry.key[:16], "grasp": int(k), "grasps": len(entry), "usable": len(usable),
                        "gate": tier, "jitter": float(info["jitter"]), "jitter_tries": int(info["tries"])}}, {}


def _grasp(obj, side: str, rng: np.random.Generator, settings: "SceneSettings", library=None):
    """The best usable grasp of ``obj`` (hand parameters in the object frame): the first ranked
    grasp that passes the quality goals, else (unless ``require_goals``) the first one that passes
    :data:`RELAXED_GRASP_GATE`; ``None`` when there is none. With ``settings.grasp_library``, a
    grasp of the object's library instead (:func:`_library_grasp`). Returns ``(grasp, rejected)``:
    ``rejected`` is the quality of the best grasp when none was usable (for the failure message;
    returned, not left on the function: a stale one named the previous object's figures)."""
    if settings.grasp_library:
        return _library_grasp(obj, side, rng, settings, library if library is not None else default_library())
    from hoi_core.grasp import synthesize_grasps

    grasps = synthesize_grasps(obj, n=settings.grasp_candidates, rng=rng,
                               hand_model=_hand_model(side, settings.mano), side=side, fast=settings.grasp_fast)
    for g in grasps:
        if _grasp_quality(g).get("passes_goals"):
            return g, {}
    best = _grasp_quality(grasps[0]) if grasps else {}
    if settings.grasp_require_goals:
        return None, best
    for g in grasps:
        if grasp_acceptable(_grasp_quality(g), False):
            return g, {}
    return None, best


def _grasp_params(g) -> dict:
    get = (lambda k: g[k]) if isinstance(g, dict) else (lambda k: getattr(g, k))
    out = {}
    for k, n in (("global_orient", 3), ("hand_pose", 45), ("betas", 10), ("transl", 3)):
        try:
            v = get(k)
        except (KeyError, AttributeError):
            v = np.zeros(n)
        v = np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v, np.float64).reshape(-1)
        if v.shape != (n,):
            raise SceneError(f"grasp {k} has shape {v.shape}, expected ({n},)")
        out[k] = v
    return out


def _grasp_quality(g) -> dict:
    q = g.get("quality") if isinstance(g, dict) else getattr(g, "quality", None)
    if q is None:
        return {}
    if not isinstance(q, dict):
        q = q.to_dict() if hasattr(q, "to_dict") else dict(vars(q))
    return {str(k): (float(v) if isinstance(v, (float, np.floating)) else
                     int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool) else v)
            for k, v in q.items() if isinstance(v, (int, float, np.number, bool, str))
            and not k.startswith(("seconds", "time"))}  # wall times would break byte-identical reruns


def pose_hand(side: str, params: dict, mano: str | None = None):
    """Vertices (V,3), joints (21,3) of the hand model (built-in, or MANO's from ``mano``) for
    ``params`` in the params' frame, the frame's wrist transform ``xTh`` (4×4), faces, and the
    rest-pose wrist position J0."""
    import torch

    from hoi_core.hand import frames

    model = _hand_model(side, mano)
    t = {k: torch.tensor(np.asarray(v, np.float32))[None] for k, v in params.items()}
    with torch.no_grad():
        out = model(**t)
        xTh = frames.wTh(model, t["global_orient"], t["betas"], t["transl"])
        rest = model(betas=t["betas"])
    return (out.vertices[0].double().numpy(), out.joints[0].double().numpy(), xTh[0].double().numpy(),
            np.asarray(model.faces, np.int64), rest.joints[0, 0].double().numpy())


def params_to_world(params: dict, wTx: np.ndarray, J0: np.ndarray) -> dict:
    """Re-express MANO-style parameters given in frame x in frame w (``wTx`` rigid): the
    rotation composes with the global orientation about the root joint J0 (rest pose)."""
    R, t = wTx[:3, :3], wTx[:3, 3]
    go = _matrix_to_rotvec(R @ _rotvec_to_matrix(params["global_orient"]))
    tr = R @ (J0 + params["transl"]) + t - J0
    return {"global_orient": go, "hand_pose": params["hand_pose"], "betas": params["betas"], "transl": tr}


def _write_mesh(out_dir: str, name: str, vertices, faces, uv=None) -> str:
    S.write_mesh_npz(os.path.join(out_dir, name), np.asarray(vertices, np.float32),
                     np.asarray(faces, np.int32), None if uv is None else np.asarray(uv, np.float32))
    return name


def compose_scene(seed: int, settings: SceneSettings | None = None, out_dir: str = ".",
                  scene_id: str = "scene", source: str | None = None, split: str | None = None,
                  write: bool = True, library=None) -> dict:
    """Sample one frame from ``seed``: an object (procedural category or mesh file), its best
    synthesised grasp, the hand posed by the hand model, a placement above/on the table, camera
    rig, lights, materials, background and clutter. Writes ``hand.npz`` (hand frame h),
    ``object.npz`` (object frame o), ``distractor_XX.npz`` and ``scene.json`` into ``out_dir``
    (when ``write``) and returns the validated spec. Raises :class:`SceneError` when no object
    out of ``settings.attempts`` gets a grasp.

    A source that cannot be used (a mesh file that cannot be loaded or repaired) is skipped for
    another source of the frame, without spending an attempt, and listed in
    ``meta.skipped_sources``. ``library``: the :class:`~hoi_core.grasp.library.GraspLibrary` used
    with ``settings.grasp_library`` (default: the process's in-memory one)."""
    st = settings or SceneSettings()
    (r_src, r_obj, r_grasp, r_place, r_rig, r_light, r_mat, r_clutter, r_side) = _split_rngs(seed, 9)
    side = st.side if st.side != "random" else ("right" if r_side.random() < 0.5 else "left")
    sources = list(st.categories) + [str(p) for p in st.mesh_files]

    obj = grasp = None
    pool_k = None
    failures, skipped, bad = [], [], set()
    for attempt in range(max(1, st.attempts)):
        cand = None
        while cand is None:
            avail = [s for s in sources if s not in bad]
            if source is not None:
                src = source
            elif avail:
                src = str(avail[int(r_src.integers(len(avail)))])
            else:
                break
            try:
                cand, k = _load_source(src, r_obj, st)
            except InputError as e:  # an unusable mesh file: skip it for another source, count it
                bad.add(src)
                skipped.append({"source": src, "error": str(e)})
                if source is not None:
                    break
        if cand is None:
            raise SceneError("no usable object source: " + "; ".join(f"{d['source']}: {d['error']}" for d in skipped))
        g, q = _grasp(cand, side, r_grasp, st, library)
        if g is not None:
            obj, grasp, pool_k = cand, g, k
            break
        figs = ", ".join(f"{k}={q[k]:.3g}" for k in ("max_penetration_mm", "n_contact_regions", "min_distance_mm")
                         if isinstance(q.get(k), (int, float)))
        failures.append(f"{cand.id}: no usable grasp" + (f" (best: {figs})" if figs else ""))
    if grasp is None:
        raise SceneError(f"no grasp found after {st.attempts} object(s): {'; '.join(failures)}")

    params_o = _grasp_params(grasp)
    v_o, j_o, oTh, hand_faces, J0 = pose_hand(side, params_o, st.mano)

    # --- placement: object yaw (+ a tilt when held), lowest point on / above the table
    held = bool(r_place.random() < st.held_prob)
    R = _rot_z(r_place.uniform(0, 2 * math.pi))
    tilt_axis = r_place.normal(size=2)
    tilt = math.radians(r_place.uniform(0.0, 25.0))
    if held:
        a = np.array([tilt_axis[0], tilt_axis[1], 0.0]) / max(np.linalg.norm(tilt_axis), 1e-9)
        R = _rotvec_to_matrix(a * tilt) @ R
    obj_w0 = obj.vertices @ R.T
    hand_w0 = v_o @ R.T
    lift = r_place.uniform(*st.lift)
    xy = r_place.uniform(-0.05, 0.05, 2)
    if not held:
        z = -obj_w0[:, 2].min()
        if hand_w0[:, 2].min() + z < 0.005:  # the hand would go through the table: lift the pair
            held = True
    if held:
        z = lift - min(obj_w0[:, 2].min(), hand_w0[:, 2].min())
    c_xy, _ = xy_disc(np.concatenate([obj_w0, hand_w0]))
    t = np.array([xy[0] - c_xy[0], xy[1] - c_xy[1], z])
    wTo = _rigid(R, t)
    wTh = wTo @ oTh
    hTo = _inv(oTh)
    v_h = _apply(hTo, v_o)
    j_h = _apply(hTo, j_o)
    params_w = params_to_world(params_o, wTo, J0)

    hand_w = _apply(wTh, v_h)
    obj_w = _apply(wTo, obj.vertices)
    wrist_w = wTh[:3, 3]
    hand_c = hand_w.mean(0)

    # --- table, clutter
    hand_mat, obj_mat = skin_material(r_mat), object_material(r_mat)
    table = None
    if st.table:
        side_len = r_mat.uniform(*st.table_size)
        size = [float(side_len), float(side_len * r_mat.uniform(0.7, 1.0))]
        table = {"wTt": _rigid(_rot_z(r_mat.uniform(-0.3, 0.3)), np.zeros(3)).tolist(),
                 "size": size, "material": table_material(r_mat)}
    n_clutter = int(r_clutter.integers(st.clutter[0], st.clutter[1] + 1))
    keep = [xy_disc(np.concatenate([obj_w, hand_w]))]
    from hoi_core.objects import CATEGORIES

    dcats = st.distractor_categories or CATEGORIES
    distractors, missed = ([], 0)
    if n_clutter:
        tsize = table["size"] if table else (2.0, 2.0)
        # the table may be yawed: keep distractors inside its inscribed axis-aligned square
        distractors, missed = place_distractors(r_clutter, n_clutter, dcats, keep,
                                                table_size=(min(tsize) * 0.9,) * 2, table_z=0.0)

    cams = sample_rig(r_rig, wrist_w, hand_c, st.rig, st.views, st.width, st.height,
                      st.distance, st.hfov_deg, 0.0 if st.table else None)
    lights = sample_lights(r_light, hand_c)
    world = sample_world(r_light, st.world_image_prob)

    os.makedirs(out_dir, exist_ok=True)
    d_specs = []
    for i, (dobj, dT) in enumerate(distractors):
        name = f"distractor_{i:02d}.npz"
        if write:
            _write_mesh(out_dir, name, dobj.vertices, dobj.faces, cylindrical_uv(dobj.vertices))
        d_specs.append({"category": dobj.category, "id": dobj.id, "mesh": name, "wTo": dT.tolist(),
                        "material": object_material(r_clutter)})
    if write:
        _write_mesh(out_dir, "hand.npz", v_h, hand_faces)
        _write_mesh(out_dir, "object.npz", obj.vertices, obj.faces, cylindrical_uv(obj.vertices))

    meta = {"placement": "held" if held else "resting", "clutter_requested": n_clutter,
            "clutter_unplaced": missed, "object_source": obj.source, "object_split": obj.split,
            "grasp_quality": _grasp_quality(grasp), "grasp_attempts": len(failures) + 1,
            "hand_params_frame": "world",
            "grasp_rank": int(grasp["rank"] if isinstance(grasp, dict) else getattr(grasp, "rank", 0))}
    if isinstance(grasp, dict) and "library" in grasp:  # (absent: synthesised for this frame)
        meta["grasp_source"] = "library"
        meta["grasp_library"] = grasp["library"]
    if pool_k is not None:
        meta["object_pool"] = {"index": int(pool_k), "size": int(st.object_pool)}
    if skipped:
        meta["skipped_sources"] = skipped
    if split is not None:
        meta["split"] = split
    spec = {
        "version": S.VERSION, "id": str(scene_id), "seed": int(seed),
        "hand": {"model": "mano" if st.mano else "builtin", "side": side,
                 **{k: [float(x) for x in params_w[k]] for k in ("global_orient", "hand_pose", "betas", "transl")},
                 "mesh": "hand.npz", "wTh": wTh.tolist(), "joints_h": j_h.tolist(),
                 "material": hand_mat},
        "object": {"category": obj.category, "id": obj.id, "mesh": "object.npz", "wTo": wTo.tolist(),
                   "material": obj_mat},
        "distractors": d_specs, "table": table, "lights": lights, "world": world, "cameras": cams,
        "render": {"samples": int(st.samples), "denoise": bool(st.denoise), "seed": int(seed) % (2**31)},
        "meta": meta,
    }
    if write:
        return S.save(spec, os.path.join(out_dir, "scene.json"))
    return S.validate(spec)
