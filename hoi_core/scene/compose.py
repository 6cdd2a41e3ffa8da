"""Composition of one hand-object frame into a :mod:`SceneSpec <hoi_core.scene.spec>`
(:func:`compose_scene`): an object (procedural category or mesh file), a grasp and the posed hand
(:mod:`~hoi_core.scene.grasps`), the placement on or above the table, then the rig, appearance
and clutter of :mod:`~hoi_core.scene.rig`, :mod:`~hoi_core.scene.appearance` and
:mod:`~hoi_core.scene.clutter`.

:func:`compose_scene` takes an int seed and splits it into independent streams (object, grasp,
placement, rig, lights, materials, clutter), so changing e.g. the clutter count never moves the
cameras of the same seed.
"""
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, fields

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.scene import spec as S
from hoi_core.scene.appearance import (cylindrical_uv, object_material, sample_lights, sample_world, skin_material,
                                       table_material)
from hoi_core.scene.clutter import MAX_CLUTTER, place_distractors, xy_disc
from hoi_core.scene.grasps import (_HAND_CACHE, RELAXED_GRASP_GATE, _grasp, _grasp_quality,  # noqa: F401
                                   _hand_model, _library_grasp, default_library, grasp_acceptable,
                                   params_to_world, pose_hand)
from hoi_core.scene.rig import RIGS, _apply, _inv, _rigid, _rot_z, _rotvec_to_matrix, sample_rig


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
