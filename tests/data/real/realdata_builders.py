"""Builders of SMALL fixtures in the published layouts of DexYCB, HO-3D v3 and ObMan.

Every fixture is real files on disk in the dataset's own conventions (RealSense integer pixel centres,
OpenGL cameras for HO-3D/ObMan, HO-3D's joint order, DexYCB's PCA hand pose and per-camera labels,
uint16 millimetre depth, colour-coded segmentations, pickled meta), generated from one scene known in
OUR conventions, so the tests can compare what the loaders read with the truth. Geometry: a MANO-format
hand (a file written like MANO's, with the built-in hand's surface, see :func:`write_mano`), sphere
objects, a table; labels and depth by ray casting (``hoi_core.estimate.raycast``).
"""
from __future__ import annotations

import pickle
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from hoi_core.geometry.transforms import look_at_cTw

F4 = np.diag([1.0, -1.0, -1.0, 1.0])
F3 = F4[:3, :3]


# ------------------------------------------------------------------------------------------ MANO
class Ch:
    """Stand-in for chumpy.ch.Ch when writing the fixture (pickles its __dict__ like chumpy)."""

    def __init__(self, x):
        self.x = np.asarray(x)
        self._cache = {}


Ch.__module__ = "chumpy.ch"


def write_mano(path: Path, side: str = "right", seed: int = 0) -> Path:
    """A MANO-format pickle (chumpy Ch arrays, scipy csc J_regressor, kintree_table, PCA pose space),
    protocol 2 like the official files. The surface is the built-in hand with the wrist cut open
    (MANO's mesh is open there too); J_regressor averages the vertices nearest the built-in rest
    joints, so joints sit where a hand's joints are."""
    import scipy.sparse

    from hoi_core.hand import numpy_hand

    rng = np.random.default_rng(seed)
    a = numpy_hand.builtin_arrays(side)
    V, F, W = a["template"], a["faces"], a["weights"]
    keep = V[F].min(axis=1)[:, 0] > -0.015
    F = F[keep]
    used = np.unique(F)
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    V, F, W = V[used], remap[F], W[used]
    n = len(V)
    # put the built-in hand's fingertip vertices at MANO's tip indices (745, 317, ...), so the 21
    # keypoints of this file are where a hand's are
    from hoi_core.hand.mano import MANO_TIPS
    perm = np.arange(n)
    for target, tip in zip(MANO_TIPS[side], remap[a["tips"]]):
        pos = int(np.nonzero(perm == tip)[0][0])
        perm[pos], perm[target] = perm[target], perm[pos]
    inv = np.empty(n, np.int64)
    inv[perm] = np.arange(n)
    V, W, F = V[perm], W[perm], inv[F]
    J16 = a["joints_template"]
    Jr = np.zeros((16, n))
    for j in range(16):
        idx = np.argsort(np.linalg.norm(V - J16[j], axis=1))[:12]
        Jr[j, idx] = 1.0 / 12
    data = {
        "v_template": Ch(V),
        "shapedirs": Ch(rng.normal(scale=1e-3, size=(n, 3, 10))),
        "posedirs": rng.normal(scale=2e-4, size=(n, 3, 135)),
        "J_regressor": scipy.sparse.csc_matrix(Jr),
        "weights": W,
        "kintree_table": np.array([[4294967295, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14],
                                   list(range(16))], dtype=np.int64),
        "f": F.astype(np.uint32),
        "hands_components": np.linalg.qr(rng.normal(size=(45, 45)))[0].T,
        "hands_mean": rng.normal(scale=0.1, size=45),
        "bs_style": "lbs", "bs_type": "lrotmin",
    }
    pkg, fake = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    fake.Ch = Ch
    pkg.ch = fake
    sys.modules.update({"chumpy": pkg, "chumpy.ch": fake})
    try:
        Path(path).write_bytes(pickle.dumps(data, protocol=2))
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    return Path(path)


def write_mano_pair(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    write_mano(folder / "MANO_LEFT.pkl", "left", seed=1)
    return write_mano(folder / "MANO_RIGHT.pkl", "right", seed=0)


# ---------------------------------------------------------------------------------------- geometry
def sphere(r: float, n_lat: int = 14, n_lon: int = 20):
    v = [[0, 0, r], [0, 0, -r]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for k in range(n_lon):
            ph = 2 * np.pi * k / n_lon
            v.append([r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), r * np.cos(th)])
    v = np.asarray(v, np.float64)
    ring = lambda i, k: 2 + (i - 1) * n_lon + (k % n_lon)   # noqa: E731
    f = []
    for k in range(n_lon):
        f.append((0, ring(1, k), ring(1, k + 1)))
        f.append((1, ring(n_lat - 1, k + 1), ring(n_lat - 1, k)))
    for i in range(1, n_lat - 1):
        for k in range(n_lon):
            a, b, c, d = ring(i, k), ring(i, k + 1), ring(i + 1, k), ring(i + 1, k + 1)
            f += [(a, c, b), (b, c, d)]
    return v, np.asarray(f, np.int64)


def write_obj(path: Path, v, f) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# fixture", "mtllib textured_simple.obj.mtl", "o object"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    lines += ["vt 0.5 0.5"] + [f"f {a + 1}/1 {b + 1}/1 {c + 1}/1" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def rot(axis, angle) -> np.ndarray:
    from hoi_core.hand.numpy_hand import rodrigues
    a = np.asarray(axis, np.float64)
    return rodrigues(a / np.linalg.norm(a) * angle)


def rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def apply(T, p):
    return np.asarray(p) @ T[:3, :3].T + T[:3, 3]


#: cTw of an OpenCV camera at ``eye`` looking at ``target`` (world z up): the toolkit's one look-at
look_at = look_at_cTw


@dataclass
class Scene:
    """A hand holding a sphere (and a distractor sphere) in frame ``w``; everything our convention."""

    side: str
    go: np.ndarray
    hp: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    hand_v: np.ndarray
    hand_f: np.ndarray
    joints: np.ndarray
    obj_v: np.ndarray          # object frame
    obj_f: np.ndarray
    wTo: np.ndarray
    dis_v: np.ndarray
    dis_wTo: np.ndarray
    distance: float            # min object-vertex to hand-vertex distance (m)
    extra: dict = field(default_factory=dict)

    def obj_world(self):
        return apply(self.wTo, self.obj_v)

    def meshes(self, with_table: bool = True, back_plane_z: float | None = None):
        out = [(self.hand_v, self.hand_f, 1), (self.obj_world(), self.obj_f, 2),
               (apply(self.dis_wTo, self.dis_v), self.obj_f, 3)]
        if with_table and "table" in self.extra:
            out.append((*self.extra["table"], 4))
        return out


def make_scene(arrays, side: str, wTl: np.ndarray, far: bool = False, seed: int = 0, table_z: float | None = -0.12,
               centre=(0.0, 0.0, 0.0)) -> Scene:
    """A scene built in a lab frame ``l`` (z up, hand near ``centre``) and expressed in ``w`` via ``wTl``."""
    from hoi_core.data.real.common import mano_to_frame, min_distance
    from hoi_core.hand import frames
    from hoi_core.hand.numpy_hand import forward_numpy
    from hoi_core.hand.poses import preset

    rng = np.random.default_rng(seed)
    go_l = (rot([1.0, 0.3, 0.2], 1.2) @ rot([0, 0, 1], 0.4))
    from hoi_core.data.real.common import rotvec
    go_l = rotvec(go_l)
    hp = preset("power", side)
    betas = rng.normal(scale=0.5, size=10)
    tr_l = np.asarray(centre, float) - np.array([0.0, 0.0, 0.0])
    v_l, j_l = forward_numpy(arrays, go_l, hp, betas, tr_l)
    wTh_l = frames.wTh(arrays, go_l, betas, tr_l)[0]
    n = -wTh_l[:3, 2]                                        # out of the palm
    obj_v, obj_f = sphere(0.03)
    c = j_l[[0, 5, 9, 13, 17]].mean(0) + n * 0.045
    for _ in range(30):                                      # bring the nearest vertex pair to 2 mm
        d = min_distance(obj_v + c, v_l)
        if abs(d - 0.002) < 2e-4:
            break
        c = c + n * (0.002 - d) * 0.8
    if far:
        c = c + n * 0.12                                     # clear of the hand: > 5 mm
    R_o = rot([0.2, 1.0, 0.1], 0.7)
    lTo = rigid(R_o, c)
    lTd = rigid(rot([1, 0, 0], 0.3), np.asarray(centre) + np.array([0.14, -0.1, -0.05]))
    go_w, tr_w = mano_to_frame(arrays, go_l, betas, tr_l, wTl)
    v_w, j_w = forward_numpy(arrays, go_w, hp, betas, tr_w)
    wTo = wTl @ lTo
    sc = Scene(side, go_w, hp, betas, tr_w, v_w, np.asarray(arrays["faces"], np.int64), j_w, obj_v, obj_f, wTo,
               obj_v * (0.025 / 0.03), wTl @ lTd, min_distance(apply(wTo, obj_v), v_w))
    if table_z is not None:
        tv = np.array([[-1, -1, table_z], [1, -1, table_z], [1, 1, table_z], [-1, 1, table_z]], float)
        sc.extra["table"] = (apply(wTl, tv + [centre[0], centre[1], 0]), np.array([[0, 1, 2], [0, 2, 3]]))
    return sc


def render(scene_meshes, K, cTw, W, H):
    from hoi_core.estimate.raycast import Raycaster
    return Raycaster(scene_meshes).render(K, cTw, W, H)


PALETTE = np.array([[40, 40, 50], [210, 160, 130], [200, 40, 40], [40, 170, 60], [150, 150, 150]], np.uint8)


def colour(labels, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = PALETTE[np.clip(labels, 0, 4)].astype(np.int16) + rng.integers(-10, 10, labels.shape + (3,))
    return np.clip(img, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------ DexYCB
DEX_W, DEX_H = 80, 60
DEX_K = np.array([[95.0, 0.0, 40.0], [0.0, 95.0, 30.0], [0.0, 0.0, 1.0]])   # ours (continuous)


def _yaml_flow(xs) -> str:
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


@dataclass
class DexFixture:
    root: Path
    scenes: dict               # name -> Scene (world = master camera frame)
    cTw: list                  # per serial, world -> camera
    frames: dict               # (subject, seq, frame) -> {"scene", "ycb_ids", "grasp", "side"}
    subjects: dict             # subject -> list of 100 sequence names
    mano: Path


def seq_name(subject_idx: int, i: int) -> str:
    return f"2020{subject_idx + 7:02d}01_{100000 + i:06d}"


def build_dexycb(root: Path, mano_dir: Path) -> DexFixture:
    """DexYCB layout: subjects 1 and 3 (indices 0 and 2), each with the 100 sequence folders the
    splits index. Data in: subject 3's 20 S0-test sequences (index 4: 6 frames, frames 0–4 near, 5 far;
    index 9: a LEFT hand; the rest 1 near frame; two grasped objects alternate), subject 1's sequence 0
    (train) and 4 (val)."""
    from hoi_core.data.real.dexycb import SERIALS, SUBJECTS, YCB_CLASSES
    from hoi_core.hand.mano import load_mano_arrays

    root = Path(root)
    mano = write_mano_pair(mano_dir)
    arrays = {s: load_mano_arrays(mano_dir / f"MANO_{s.upper()}.pkl", side=s) for s in ("right", "left")}
    # the rig in the lab frame (z up, hand at the origin); world = camera 0 (the master)
    rig = []
    for k in range(8):
        a = 2 * np.pi * k / 8 + 0.2
        eye = np.array([0.5 * np.cos(a), 0.5 * np.sin(a), 0.22 + 0.06 * (k % 2)])
        rig.append(look_at(eye, [0.0, 0.0, 0.0]))
    wTl = rig[0]
    cTw = [c @ np.linalg.inv(wTl) for c in rig]
    scenes = {"near": make_scene(arrays["right"], "right", wTl, far=False, seed=0),
              "far": make_scene(arrays["right"], "right", wTl, far=True, seed=0),
              "left": make_scene(arrays["left"], "left", wTl, far=False, seed=2)}
    calib = root / "calibration"
    ext = calib / "extrinsics_20200702_151821"
    ext.mkdir(parents=True)
    lines = ["extrinsics:"]
    for s, c in zip(SERIALS, cTw):
        lines.append(f"  '{s}': {_yaml_flow(np.linalg.inv(c)[:3, :4].ravel())}")
    lines.append(f"  apriltag: {_yaml_flow(np.eye(4)[:3, :4].ravel())}")
    lines.append(f"master: '{SERIALS[0]}'")
    (ext / "extrinsics.yml").write_text("\n".join(lines) + "\n")
    (calib / "intrinsics").mkdir()
    for s in SERIALS:
        (calib / "intrinsics" / f"{s}_{DEX_W}x{DEX_H}.yml").write_text(
            f"color: {{fx: {DEX_K[0, 0]}, fy: {DEX_K[1, 1]}, ppx: {DEX_K[0, 2] - 0.5}, ppy: {DEX_K[1, 2] - 0.5}}}\n"
            f"depth: {{fx: 1.0, fy: 1.0, ppx: 0.0, ppy: 0.0}}\n")
    for name, sc in scenes.items():
        d = calib / f"mano_fixture_{name}"
        d.mkdir()
        (d / "mano.yml").write_text("betas:\n" + "".join(f"- {b!r}\n" for b in sc.betas.tolist()))
    ov, of = scenes["near"].obj_v, scenes["near"].obj_f
    for oid in (5, 10, 3):
        write_obj(root / "models" / YCB_CLASSES[oid] / "textured_simple.obj", ov, of)
    write_obj(root / "models" / YCB_CLASSES[14] / "textured_simple.obj", scenes["near"].dis_v, of)
    # renders per scene and camera (shared by every sequence that uses the scene)
    views = {name: [render(sc.meshes(), DEX_K, c, DEX_W, DEX_H) for c in cTw] for name, sc in scenes.items()}
    frames, subjects = {}, {}
    for si in (0, 2):
        subj = SUBJECTS[si]
        names = [seq_name(si, i) for i in range(100)]
        subjects[subj] = names
        for nm in names:
            (root / subj / nm).mkdir(parents=True)
        plan = {0: ["near"], 4: ["near"]} if si == 0 else {i: ["near"] for i in range(4, 100, 5)}
        if si == 2:
            plan[4] = ["near"] * 5 + ["far"]
            plan[9] = ["left"]
        for i, fr_scenes in plan.items():
            grasp_id = 5 if (i // 5) % 2 == 0 else 10
            ycb_ids = [grasp_id, 14]
            sc_name = fr_scenes[0]
            _write_dex_sequence(root / subj / names[i], fr_scenes, scenes, views, cTw, ycb_ids, 0,
                                arrays, sc_name)
            for f, s in enumerate(fr_scenes):
                frames[(subj, names[i], f)] = {"scene": s, "ycb_ids": ycb_ids, "grasp": 0,
                                               "side": scenes[s].side}
    return DexFixture(root, scenes, cTw, frames, subjects, mano)


def _write_dex_sequence(sdir: Path, fr_scenes, scenes, views, cTw, ycb_ids, grasp_ind, arrays, first):
    from hoi_core.data.real.common import mano_to_frame
    from hoi_core.data.real.dexycb import SERIALS

    side = scenes[first].side
    meta = ["serials:"] + [f"- '{s}'" for s in SERIALS] + [
        f"num_frames: {len(fr_scenes)}", "ycb_ids:"] + [f"- {i}" for i in ycb_ids] + [
        f"ycb_grasp_ind: {grasp_ind}", "mano_sides:", f"- {side}", "mano_calib:", f"- fixture_{first}",
        "extrinsics: '20200702_151821'"]
    (sdir / "meta.yml").write_text("\n".join(meta) + "\n")
    for ci, s in enumerate(SERIALS):
        d = sdir / s
        d.mkdir()
        for f, name in enumerate(fr_scenes):
            sc = scenes[name]
            a = arrays[sc.side]
            labels, depth = views[name][ci]
            seg = np.zeros(labels.shape, np.uint8)
            seg[labels == 1] = 255
            seg[labels == 2] = ycb_ids[grasp_ind]
            seg[labels == 3] = ycb_ids[1 - grasp_ind]
            Image.fromarray(colour(labels, ci)).save(d / f"color_{f:06d}.jpg", quality=95)
            Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(d / f"aligned_depth_to_color_{f:06d}.png")
            T = cTw[ci]
            go_c, t_c = mano_to_frame(a, sc.go, sc.betas, sc.transl, T)
            pca = a["pca"]
            coeffs = (sc.hp - pca.mean) @ pca.components.T
            j_c = apply(T, sc.joints)
            uv = (j_c @ DEX_K.T)[:, :2] / j_c[:, 2:3] - 0.5
            pose_y = np.stack([(T @ sc.wTo)[:3], (T @ sc.dis_wTo)[:3]])
            np.savez(d / f"labels_{f:06d}.npz", seg=seg, pose_y=pose_y.astype(np.float32),
                     pose_m=np.concatenate([go_c, coeffs, t_c])[None].astype(np.float32),
                     joint_3d=j_c[None].astype(np.float32), joint_2d=uv[None].astype(np.float32))


# -------------------------------------------------------------------------------------------- HO-3D
HO_W, HO_H = 80, 60
HO_K = np.array([[90.0, 0.0, 40.0], [0.0, 90.0, 30.0], [0.0, 0.0, 1.0]])
HO_DEPTH_SCALE = 0.00012498664727900177


@dataclass
class HoFixture:
    root: Path
    scenes: dict            # "SEQ/ID" -> Scene (world = OpenCV camera)
    mano: Path


def _ho3d_order(ours21):
    from hoi_core.hand.skeleton import KEYPOINTS_FROM_JOINTS_AND_TIPS
    out = np.empty_like(ours21)
    out[KEYPOINTS_FROM_JOINTS_AND_TIPS] = ours21
    return out


def build_ho3d(root: Path, mano_dir: Path) -> HoFixture:
    """HO-3D layout: train sequences ABF10 (2 frames, seg at half resolution) and MC1 (1 frame, no
    seg folder), an evaluation sequence SM1 with a wrist-only frame; train.txt / evaluation.txt."""
    from hoi_core.data.real.common import mano_to_frame, rotvec
    from hoi_core.hand.mano import load_mano_arrays

    root = Path(root)
    mano = write_mano_pair(mano_dir)
    arrays = load_mano_arrays(mano_dir / "MANO_RIGHT.pkl", side="right")
    # camera = world (OpenCV); the lab frame puts the hand 0.42 m in front of it
    wTl = rigid(rot([1, 0, 0], -np.pi / 2 - 0.3), [0.0, 0.02, 0.42])
    write_obj(root / "models" / "006_mustard_bottle" / "textured_simple.obj", *sphere(0.03))
    scenes = {}
    listing = {"train": [], "evaluation": []}
    for split, seq, fids, with_seg in (("train", "ABF10", ["0000", "0001"], True), ("train", "MC1", ["0003"], False),
                                       ("evaluation", "SM1", ["0000"], False)):
        d = root / split / seq
        for sub in ("rgb", "depth", "meta") + (("seg",) if with_seg else ()):
            (d / sub).mkdir(parents=True, exist_ok=True)
        for k, fid in enumerate(fids):
            sc = make_scene(arrays, "right", wTl, seed=10 + k, table_z=None)
            back = (np.array([[-2, -2, 1.2], [2, -2, 1.2], [2, 2, 1.2], [-2, 2, 1.2]], float),
                    np.array([[0, 2, 1], [0, 3, 2]]))
            labels, depth = render(sc.meshes(with_table=False) + [(*back, 4)], HO_K, np.eye(4), HO_W, HO_H)
            Image.fromarray(colour(labels, k)).save(d / "rgb" / f"{fid}.jpg", quality=95)
            q = np.round(depth / HO_DEPTH_SCALE).astype(np.int64)
            enc = np.zeros((HO_H, HO_W, 3), np.uint8)
            enc[..., 0], enc[..., 1] = q % 256, q // 256
            Image.fromarray(enc).save(d / "depth" / f"{fid}.png")
            if with_seg:
                Kh = HO_K.copy()
                Kh[:2] *= 0.5
                lh, _ = render(sc.meshes(with_table=False), Kh, np.eye(4), HO_W // 2, HO_H // 2)
                seg = np.zeros((HO_H // 2, HO_W // 2, 3), np.uint8)
                seg[lh == 1, 2] = 255
                seg[lh == 2, 1] = 255
                Image.fromarray(seg).save(d / "seg" / f"{fid}.png")
            go_gl, t_gl = mano_to_frame(arrays, sc.go, sc.betas, sc.transl, F4)
            R_gl = F3 @ sc.wTo[:3, :3]
            meta = {"camMat": np.array([[HO_K[0, 0], 0, HO_K[0, 2] - 0.5], [0, HO_K[1, 1], HO_K[1, 2] - 0.5], [0, 0, 1]]),
                    "handPose": np.concatenate([go_gl, sc.hp]).astype(np.float32),
                    "handTrans": t_gl.astype(np.float32), "handBeta": sc.betas.astype(np.float32),
                    "handJoints3D": _ho3d_order(apply(F4, sc.joints)).astype(np.float32),
                    "objRot": rotvec(R_gl).reshape(3, 1).astype(np.float32),
                    "objTrans": (F3 @ sc.wTo[:3, 3]).astype(np.float32), "objName": "006_mustard_bottle",
                    "objLabel": 5, "objCorners3DRest": np.zeros((8, 3), np.float32)}
            if split == "evaluation":
                meta.update(handJoints3D=apply(F4, sc.joints)[0].astype(np.float32), handPose=None, handTrans=None,
                            handBeta=None, handBoundingBox=[10, 10, 50, 50])
            (d / "meta" / f"{fid}.pkl").write_bytes(pickle.dumps(meta, protocol=2))
            scenes[f"{seq}/{fid}"] = sc
            listing[split].append(f"{seq}/{fid}")
    for split, lines in listing.items():
        (root / f"{split}.txt").write_text("\n".join(lines) + "\n")
    return HoFixture(root, scenes, mano)


# ------------------------------------------------------------------------------------------- ObMan
OB_K = np.array([[480.0, 0.0, 128.0], [0.0, 480.0, 128.0], [0.0, 0.0, 1.0]])


@dataclass
class ObFixture:
    root: Path
    shapenet: Path
    scenes: dict            # prefix -> Scene (world = OpenCV camera)
    scale: float
    mano: Path


def build_obman(root: Path, shapenet: Path, mano_dir: Path, n: int = 2) -> ObFixture:
    """ObMan layout (test split, ``n`` frames of 256×256) and a ShapeNet folder with the model."""
    from hoi_core.hand.mano import load_mano_arrays

    root, shapenet = Path(root), Path(shapenet)
    mano = write_mano_pair(mano_dir)
    arrays = load_mano_arrays(mano_dir / "MANO_RIGHT.pkl", side="right")
    s = 0.06
    unit_v, unit_f = sphere(0.5)
    write_obj(shapenet / "02876657" / "abc123" / "models" / "model_normalized.obj", unit_v, unit_f)
    wTl = rigid(rot([1, 0, 0], -np.pi / 2 - 0.2), [0.0, 0.0, 0.75])
    for sub in ("rgb", "segm", "depth", "meta"):
        (root / "test" / sub).mkdir(parents=True)
    scenes = {}
    for k in range(n):
        prefix = f"{k:08d}"
        sc = make_scene(arrays, "right", wTl, seed=20 + k, table_z=None)
        # the object is the normalised model scaled by s: express it so (same sphere, radius 0.03)
        sc.obj_v = unit_v * s
        labels, depth = render(sc.meshes(with_table=False)[:2], OB_K, np.eye(4), 256, 256)
        Image.fromarray(colour(labels, k)).save(root / "test" / "rgb" / f"{prefix}.jpg", quality=95)
        seg = np.zeros((256, 256, 3), np.uint8)
        seg[..., 2][labels == 1] = 22
        seg[..., 2][labels == 2] = 100
        seg[:20, :20, 2] = 5                      # "body": background for the hand/object classes
        seg[..., 1] = 100                         # the green channel is not the 'all' segmentation
        Image.fromarray(seg).save(root / "test" / "segm" / f"{prefix}.png")
        fg = depth > 0
        dmin, dmax = float(depth[fg].min()), float(depth[fg].max())
        c = np.zeros((256, 256), np.uint8)
        c[fg] = np.round(1 + 254 * (depth[fg] - dmax) / (dmin - dmax)).astype(np.uint8)
        enc = np.zeros((256, 256, 3), np.uint8)
        enc[..., 2] = c
        Image.fromarray(enc).save(root / "test" / "depth" / f"{prefix}.png")
        A_cv = rigid(sc.wTo[:3, :3] * s, sc.wTo[:3, 3])
        uv = (sc.joints @ OB_K.T)[:, :2] / sc.joints[:, 2:3]
        meta = {"coords_2d": uv.astype(np.float32), "coords_3d": apply(F4, sc.joints).astype(np.float32),
                "verts_3d": apply(F4, sc.hand_v).astype(np.float32), "side": "right",
                "hand_pose": sc.hp.astype(np.float32), "pca_pose": np.zeros(45, np.float32),
                "shape": sc.betas.astype(np.float32), "affine_transform": (F4 @ A_cv).astype(np.float32),
                "class_id": "02876657", "sample_id": "abc123",
                "obj_path": "/sequoia/data2/dataset/shapenet/ShapeNetCore.v2/02876657/abc123/models/model_normalized.pkl",
                "obj_scale": s, "depth_min": dmin, "depth_max": dmax, "hand_depth_min": dmin, "hand_depth_max": dmax,
                "obj_depth_min": dmin, "obj_depth_max": dmax, "grasp_quality": 0.5, "sh_coeffs": np.zeros(9)}
        (root / "test" / "meta" / f"{prefix}.pkl").write_bytes(pickle.dumps(meta, protocol=2))
        scenes[prefix] = sc
    return ObFixture(root, shapenet, scenes, s, mano)
