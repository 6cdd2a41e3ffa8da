"""Grasp libraries: synthesise an object's grasps once, reuse them in every frame that shows it.

Grasp synthesis is the cost of planning (seconds to a minute per object on 2 busy cores; see
docs/jobs.md for the profile). A *library entry* holds ``size`` ranked grasps of one object by one
hand with one set of synthesis settings, the object's collision pieces for the simulation
(V-HACD of a concave object alone takes seconds) and the quality figures of each grasp. The
planner draws one grasp of the entry per frame with the frame's RNG and perturbs it a little
(:func:`perturb`), re-checking penetration, contact and simulation of the perturbed pose.

Identity (:func:`library_key`): sha256 of the object mesh content (float64 vertices, int64
faces), the hand (model name, side, a hash of its template, faces and skinning), the settings
(grasps per entry, ``fast``) and :data:`LIBRARY_VERSION`. The synthesis seed is derived from the
key, so an entry's content does not depend on which frame, shard or job made it: a plan made
with a cold library equals one made with a warm library.

On disk (:class:`GraspLibrary` with a root folder; the planner uses ``<job out>/grasps/`` or
``--grasp-cache DIR``)::

    ROOT/<key>.npz              one entry: arrays + a JSON "meta" string (format, key, object,
                                hand, settings, per-grasp init/rank/quality, synthesis seconds)
    ROOT/hand-<hash>.npz        the hand's simulation pieces (computed once per hand geometry)
    ROOT/.locks/<key>.lock      file locks (filelock)

Writes go to a temporary file in ROOT, then ``os.replace``: a reader sees a whole entry or none.
The synthesis of a missing entry runs under the entry's file lock and re-checks the file first, so
shards running at the same time into one ROOT never synthesise the same object twice; a shard
that needs an entry another shard is making waits for it. A cold entry is decoded from the same
bytes that were written, so the first frame uses exactly the values later frames read back.
Bump :data:`LIBRARY_VERSION` when synthesis changes: old entries are then simply not found.
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("hoi.grasp.library")

LIBRARY_FORMAT = "hoi-grasp-library"
#: Bump when synthesis or the entry layout changes (keys change, old entries are ignored).
LIBRARY_VERSION = 2  # 2: the proxy term's object points from the seeded sampler (issue 17, D1)

#: Per-frame perturbation at ``jitter = 1`` (standard deviations): every finger joint angle, a
#: common closure factor of the articulation, a rotation of the whole hand about the grasp centre
#: (mean of the fingertips), a translation.
JITTER = {"joint_rad": 0.03, "closure": 0.04, "rotation_deg": 1.5, "translation_m": 0.001}
#: Perturbation attempts per frame (each at half the previous scale) before the grasp is used as
#: stored.
JITTER_TRIES = 3

_PARAMS = (("global_orient", 3), ("hand_pose", 45), ("betas", 10), ("transl", 3))


@dataclass(frozen=True)
class LibrarySettings:
    """What an entry is synthesised with (part of its key)."""

    size: int = 4  # grasps per object
    fast: bool = True  # synthesize_grasps(fast=...)

    def to_dict(self) -> dict:
        return {"size": int(self.size), "fast": bool(self.fast), "simulate": True, "volume": False}


def mesh_hash(vertices, faces) -> str:
    """sha256 of a mesh's content (float64 little-endian vertices, int64 faces, their shapes)."""
    v = np.ascontiguousarray(vertices, "<f8")
    f = np.ascontiguousarray(faces, "<i8")
    h = hashlib.sha256(f"{v.shape}|{f.shape}|".encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def hand_identity(model) -> dict:
    """Name, side and a geometry hash of a hand model."""
    a = model.arrays
    h = hashlib.sha256()
    for k in ("template", "weights", "joints_template", "shapedirs", "posedirs"):
        if a.get(k) is not None:
            h.update(k.encode())
            h.update(np.ascontiguousarray(a[k], "<f8").tobytes())
    h.update(np.ascontiguousarray(getattr(model, "faces_closed", model.faces), "<i8").tobytes())
    return {"name": str(getattr(model, "name", "hand")), "side": str(model.side), "geometry": h.hexdigest()[:20]}


def library_key(obj_hash: str, hand: dict, settings: LibrarySettings) -> str:
    doc = {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION, "object": obj_hash, "hand": hand,
           "settings": settings.to_dict()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def key_seed(key: str) -> int:
    """The synthesis seed of an entry: a function of its key only."""
    return int(key[:15], 16)


@dataclass
class LibraryEntry:
    key: str
    meta: dict
    params: dict  # name -> (K, n) float64
    qualities: list  # K dicts (JSON figures of each grasp, as synthesised)
    sim: object  # hoi_core.grasp.quality.SimObject (from the stored pieces)
    origin: str = ""  # "synthesised" | "disk" | "memory": how this process got it (never in plans)

    def __len__(self) -> int:
        return len(self.qualities)

    def grasp_params(self, k: int) -> dict:
        return {name: self.params[name][k].copy() for name, _ in _PARAMS}


# ------------------------------------------------------------------------------------------------
# encoding (the same bytes are written and decoded, cold or warm)


def _jsonable_quality(q: dict) -> dict:
    out = {}
    for k, v in q.items():
        if k.startswith(("seconds", "time")) or isinstance(v, dict):
            continue  # wall times and search statistics: not figures of the grasp
        if isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[k] = float(v)
        elif isinstance(v, str):
            out[k] = v
        elif isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
            out[k] = list(v)
    return out


def encode_entry(key: str, meta: dict, grasps: list, sim) -> bytes:
    arrays = {}
    for name, n in _PARAMS:
        arrays[name] = np.array([np.asarray(getattr(g, name), np.float64).reshape(n) for g in grasps],
                                np.float64).reshape(len(grasps), n)
    pieces = [np.asarray(p, np.float64).reshape(-1, 3) for p in sim.pieces]
    arrays["sim_vertices"] = np.concatenate(pieces) if pieces else np.zeros((0, 3))
    arrays["sim_counts"] = np.array([len(p) for p in pieces], np.int64)
    arrays["sim_com"] = np.asarray(sim.com, np.float64)
    meta = dict(meta, key=key, grasps=[{"rank": int(g.rank), "init": str(g.init),
                                        "quality": _jsonable_quality(g.quality)} for g in grasps],
                sim={"mass": float(sim.mass), "volume": float(sim.volume), "method": str(sim.method)})
    arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def decode_entry(data: bytes, origin: str = "") -> LibraryEntry:
    from hoi_core.grasp.quality import SimObject

    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != LIBRARY_FORMAT or meta.get("version") != LIBRARY_VERSION:
            raise ValueError(f"not a {LIBRARY_FORMAT} v{LIBRARY_VERSION} entry")
        params = {name: np.array(z[name], np.float64).reshape(-1, n) for name, n in _PARAMS}
        counts = np.asarray(z["sim_counts"], np.int64)
        sv = np.asarray(z["sim_vertices"], np.float64)
        pieces = np.split(sv, np.cumsum(counts)[:-1]) if len(counts) else []
        com = np.asarray(z["sim_com"], np.float64)
    s = meta["sim"]
    sim = SimObject.from_pieces(pieces, com, s["mass"], s["volume"], s["method"])
    return LibraryEntry(key=meta["key"], meta=meta, params=params,
                        qualities=[g["quality"] for g in meta["grasps"]], sim=sim, origin=origin)


def _atomic_write_bytes(path: str, data: bytes) -> None:
    from hoi_core import atomic

    atomic.write_bytes(path, data)


# ------------------------------------------------------------------------------------------------
# the library


@dataclass
class _Hand:
    zones: object
    faces: np.ndarray
    labels: np.ndarray
    pieces: np.ndarray
    J0: np.ndarray
    identity: dict = field(default_factory=dict)


class GraspLibrary:
    """Grasp library entries by key: in memory (an LRU of ``memory`` entries) and, with ``root``,
    on disk shared by every process using the same folder (see the module docstring)."""

    def __init__(self, root=None, memory: int = 256, lock_timeout: float = -1):
        self.root = None if root is None else os.path.abspath(os.fspath(root))
        self.memory = int(memory)
        self.lock_timeout = lock_timeout
        self._mem: OrderedDict = OrderedDict()
        self._hands: dict = {}
        self.stats = {"synthesised": 0, "disk": 0, "memory": 0, "synth_seconds": 0.0}

    # -- paths and locks -------------------------------------------------------------------------
    def entry_path(self, key: str) -> str:
        return os.path.join(self.root, f"{key}.npz")

    def _lock(self, name: str):
        from filelock import FileLock

        d = os.path.join(self.root, ".locks")
        os.makedirs(d, exist_ok=True)
        return FileLock(os.path.join(d, f"{name}.lock"), timeout=self.lock_timeout)

    def _read(self, key: str, origin: str):
        p = self.entry_path(key)
        try:
            with open(p, "rb") as f:
                data = f.read()
        except FileNotFoundError:
            return None
        try:
            e = decode_entry(data, origin)
        except Exception as err:  # noqa: BLE001 - a damaged file is rebuilt (under the lock)
            log.warning("grasp library entry %s is unreadable (%s): synthesising it again", p, err)
            return None
        return e if e.key == key else None

    # -- hands -----------------------------------------------------------------------------------
    def hand(self, model) -> _Hand:
        """Zones, faces, part labels, simulation pieces and rest wrist joint of ``model`` (the
        pieces, ~2-8 s to compute, are kept in ROOT and seeded into the synthesiser's cache)."""
        import torch

        from hoi_core.grasp import synthesize as SY

        hid = id(model)
        if hid in self._hands:
            return self._hands[hid]
        zones = SY.hand_zones(model)
        pkey = SY.sim_pieces_key(model, zones)
        pieces = SY._SIM_PIECES.get(pkey)
        if pieces is None and self.root is not None:
            path = os.path.join(self.root, f"hand-{pkey[:24]}.npz")
            pieces = self._read_pieces(path)
            if pieces is None:
                with self._lock(f"hand-{pkey[:24]}"):
                    pieces = self._read_pieces(path)
                    if pieces is None:
                        pieces = np.asarray(SY._sim_pieces(model, zones), np.int64)
                        buf = io.BytesIO()
                        np.savez(buf, pieces=pieces)
                        _atomic_write_bytes(path, buf.getvalue())
            SY._SIM_PIECES[pkey] = pieces
        if pieces is None:
            pieces = SY._sim_pieces(model, zones)
        with torch.no_grad():
            J0 = model.rest_joints(torch.zeros(1, 10))[0, 0].double().numpy()
        h = _Hand(zones=zones, faces=np.asarray(getattr(model, "faces_closed", model.faces), np.int64),
                  labels=zones.labels, pieces=np.asarray(pieces), J0=J0, identity=hand_identity(model))
        self._hands[hid] = h
        return h

    @staticmethod
    def _read_pieces(path):
        try:
            with np.load(path, allow_pickle=False) as z:
                return np.asarray(z["pieces"], np.int64)
        except (FileNotFoundError, OSError, KeyError, ValueError):
            return None

    # -- entries ---------------------------------------------------------------------------------
    def key(self, obj, model, settings: LibrarySettings) -> str:
        return library_key(mesh_hash(obj.vertices, obj.faces), self.hand(model).identity, settings)

    def get(self, obj, model, settings: LibrarySettings) -> LibraryEntry:
        """The entry of ``obj`` (an ObjectMesh or anything with vertices/faces) for ``model``:
        from memory, from ROOT, or synthesised now (and written to ROOT)."""
        key = self.key(obj, model, settings)
        if key in self._mem:
            self._mem.move_to_end(key)
            self.stats["memory"] += 1
            return self._mem[key]
        e = None
        if self.root is not None:
            e = self._read(key, "disk")
            if e is None:
                with self._lock(key):
                    e = self._read(key, "disk")  # another process may have made it meanwhile
                    if e is None:
                        data = self._synthesise(obj, model, settings, key)
                        _atomic_write_bytes(self.entry_path(key), data)
                        e = decode_entry(data, "synthesised")
        else:
            e = decode_entry(self._synthesise(obj, model, settings, key), "synthesised")
        self.stats["synthesised" if e.origin == "synthesised" else "disk"] += 1
        self._mem[key] = e
        while len(self._mem) > self.memory:
            self._mem.popitem(last=False)
        return e

    def _synthesise(self, obj, model, settings: LibrarySettings, key: str) -> bytes:
        from hoi_core.grasp import quality as Q
        from hoi_core.grasp.synthesize import synthesize_grasps

        self.hand(model)  # simulation pieces from ROOT when there
        t0 = time.perf_counter()
        ov = np.asarray(obj.vertices, np.float64)
        of = np.asarray(obj.faces, np.int64)
        sim = Q.SimObject(ov, of)
        grasps = synthesize_grasps((ov, of), n=settings.size, rng=key_seed(key), hand_model=model,
                                   side=model.side, fast=settings.fast, sim_object=sim, volume=False)
        dt = time.perf_counter() - t0
        self.stats["synth_seconds"] += dt
        search = grasps[0].quality.get("search", {}) if grasps else {}
        meta = {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION,
                "object": {"id": str(getattr(obj, "id", "")), "category": str(getattr(obj, "category", "")),
                           "source": str(getattr(obj, "source", "")), "hash": mesh_hash(ov, of),
                           "n_vertices": int(len(ov)), "n_faces": int(len(of))},
                "hand": self.hand(model).identity, "settings": settings.to_dict(), "seed": key_seed(key),
                "synthesis": {"seconds": round(dt, 3), "search": search}}
        log.info("grasp library: synthesised %d grasps of %s in %.1f s", len(grasps),
                 meta["object"]["id"] or key[:12], dt)
        return encode_entry(key, meta, grasps, sim)


# ------------------------------------------------------------------------------------------------
# per-frame use


def _rotvec_to_matrix(r) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(r, np.float64)).as_matrix()


def _matrix_to_rotvec(R) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_rotvec()


def pose(model, params: dict):
    """(vertices (V,3), joints (21,3)) of the hand posed by ``params`` (float64)."""
    import torch

    t = {k: torch.tensor(np.asarray(v, np.float32))[None] for k, v in params.items()}
    with torch.no_grad():
        out = model(**t)
    return out.vertices[0].double().numpy(), out.joints[0].double().numpy()


def perturb_params(params: dict, rng: np.random.Generator, scale: float, pivot, J0, side: str) -> dict:
    """A perturbed copy of grasp ``params`` (object frame): :data:`JITTER` x ``scale``; the hand
    turns about ``pivot`` and the articulation stays within the joint limits."""
    from hoi_core.hand import limits as hand_limits

    j = JITTER
    hp = np.asarray(params["hand_pose"], np.float64)
    hp = hp * (1.0 + rng.normal(0.0, j["closure"] * scale)) + rng.normal(0.0, j["joint_rad"] * scale, hp.shape)
    hp = np.asarray(hand_limits.clamp(hp, side=side), np.float64)
    axis = rng.normal(size=3)
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    dR = _rotvec_to_matrix(axis * math.radians(rng.normal(0.0, j["rotation_deg"] * scale)))
    dt = rng.normal(0.0, j["translation_m"] * scale, 3)
    R = _rotvec_to_matrix(params["global_orient"])
    pivot = np.asarray(pivot, np.float64)
    tr = dR @ (J0 + np.asarray(params["transl"], np.float64) - pivot) + pivot - J0 + dt
    return {"global_orient": _matrix_to_rotvec(dR @ R), "hand_pose": hp,
            "betas": np.asarray(params["betas"], np.float64).copy(), "transl": tr}


def settle(params: dict, vertices: np.ndarray, obj, allowance: float = 0.001, max_move: float = 0.004):
    """Move a perturbed hand out of the object: the translation that brings the deepest vertex to
    ``allowance`` depth along the depth-weighted mean direction from the penetrating vertices to
    their closest surface points (at most ``max_move``). Returns (params, moved) — unchanged when
    nothing is deeper than ``allowance`` or the pushes cancel (fingers pressing from both sides)."""
    import point_cloud_utils as pcu

    ov = np.ascontiguousarray(obj.vertices, np.float64)
    of = np.ascontiguousarray(obj.faces, np.int32)
    s, fi, bc = pcu.signed_distance_to_mesh(np.ascontiguousarray(vertices, np.float64), ov, of)
    s = np.asarray(s, np.float64).reshape(-1)
    inside = s < -allowance
    if not inside.any():
        return params, False
    fi = np.asarray(fi).reshape(-1)[inside]
    bc = np.asarray(bc).reshape(-1, 3)[inside]
    closest = np.einsum("ij,ijk->ik", bc, ov[of[fi]])
    push = closest - vertices[inside]  # toward the surface (outward for inside points)
    d = push / np.maximum(np.linalg.norm(push, axis=1, keepdims=True), 1e-12)
    w = -s[inside]
    u = (d * w[:, None]).sum(0)
    if np.linalg.norm(u) < 0.5 * w.sum():  # opposing pushes: a translation cannot resolve it
        return params, False
    u /= np.linalg.norm(u)
    along = np.maximum(push @ u, 0.0) - allowance * (d @ u)  # depth of each vertex along u
    move = float(min(max(along.max(), 0.0), max_move))
    if move <= 0:
        return params, False
    out = dict(params)
    out["transl"] = np.asarray(params["transl"], np.float64) + u * move
    return out, True


def check(entry: LibraryEntry, obj, hand: _Hand, vertices) -> dict:
    """Quality figures of a posed hand against the entry's object: exact penetration, contact
    regions, distance (:func:`hoi_core.grasp.quality.static_quality`, no intersection volume) and
    the simulation displacement with the stored collision pieces; ``passes_goals``."""
    from hoi_core.grasp import quality as Q

    ov = np.asarray(obj.vertices, np.float64)
    of = np.asarray(obj.faces, np.int64)
    q = Q.static_quality(vertices, hand.faces, hand.labels, ov, of, volume=False)
    q["sim_displacement_cm"] = Q.simulation_displacement(entry.sim, vertices, hand.faces, pieces=hand.pieces) * 100.0
    q["passes_goals"] = Q.passes(q, with_sim=True)
    return q


def perturb(entry: LibraryEntry, k: int, obj, model, hand: _Hand, rng: np.random.Generator,
            jitter: float, accept) -> tuple[dict, dict, dict]:
    """Grasp ``k`` of ``entry`` for one frame: up to :data:`JITTER_TRIES` perturbations (scale
    ``jitter``, halved each try), each moved out of the object if it went in (:func:`settle`),
    the first whose re-checked quality ``accept(q)`` takes is used;
    else the stored grasp. Returns (params, quality, info) with info = {"jitter": scale used (0:
    the stored grasp), "tries": perturbations tried}."""
    base = entry.grasp_params(k)
    if jitter <= 0:
        return base, dict(entry.qualities[k]), {"jitter": 0.0, "tries": 0}
    _v, joints = pose(model, base)
    pivot = joints[[4, 8, 12, 16, 20]].mean(0)  # the fingertips (manopth keypoint order)
    scale = float(jitter)
    for t in range(JITTER_TRIES):
        p = perturb_params(base, rng, scale, pivot, hand.J0, model.side)
        v, _j = pose(model, p)
        p, moved = settle(p, v, obj)
        if moved:
            v, _j = pose(model, p)
        q = check(entry, obj, hand, v)
        if accept(q):
            return p, q, {"jitter": scale, "tries": t + 1}
        scale *= 0.5
    return base, dict(entry.qualities[k]), {"jitter": 0.0, "tries": JITTER_TRIES}


__all__ = ["GraspLibrary", "LibraryEntry", "LibrarySettings", "library_key", "mesh_hash", "hand_identity",
           "perturb", "perturb_params", "check", "JITTER", "LIBRARY_VERSION"]
