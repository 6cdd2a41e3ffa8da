"""Helpers shared by the add-on tests: generated results and dataset frames (real files)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoi_core.geometry.transforms import look_at_cTw


def evaluated_world_vertices(bpy, obj):
    """World-frame vertices of ``obj`` after its modifiers and armature (the evaluated mesh)."""
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    v = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", v)
    M = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    return v.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]


#: cTw of an OpenCV camera at ``eye`` looking at ``target`` (y down): the toolkit's one look-at
look_at = look_at_cTw


def write_png(path, w, h, seed=0):
    from PIL import Image

    rng = np.random.default_rng(seed)
    img = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    Image.fromarray(img).save(path)
    return path


def make_result(tmp, *, params=True, joints=True, per_view=True, colors=True, name="res"):
    """A generated result: the built-in hand posed with known parameters, a box object, three
    cameras (one with fx != fy and an off-centre principal point, one portrait), images."""
    from hoi_core import result as R
    from hoi_core.hand import numpy_hand, poses
    from hoi_core.scene import spec

    arrays = numpy_hand.builtin_arrays("right")
    go = np.array([0.3, -0.5, 1.2])
    hp = poses.preset("pinch", "right")
    betas = np.linspace(-1, 1, 10)
    transl = np.array([0.05, -0.02, 0.8])
    verts, joints21 = numpy_hand.forward_numpy(arrays, go, hp, betas, transl)
    wTh = np.eye(4)
    wTh[:3, 3] = joints21[0]
    c, s = np.cos(0.4), np.sin(0.4)
    wTh[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    hTw = np.linalg.inv(wTh)
    hand_w = R.Mesh(verts, arrays["faces"],
                    (np.random.default_rng(1).random((len(verts), 3)) * 255).astype(np.uint8) if colors else None)
    bv, bf = spec.box((0.06, 0.04, 0.1), center=tuple(joints21[9] + [0.0, 0.0, 0.04]))
    obj_w = R.Mesh(np.asarray(bv), np.asarray(bf))
    target = joints21[0]
    views = []
    cams = [((0.6, 0.0, 1.2), 256, 256, (300.0, 300.0, 128.0, 128.0)),
            ((0.0, 0.7, 1.0), 320, 240, (420.0, 380.0, 170.5, 110.25)),
            ((-0.5, -0.5, 1.4), 200, 300, (260.0, 260.0, 90.0, 160.0))]
    for i, (eye, w, h, (fx, fy, cx, cy)) in enumerate(cams):
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        img = write_png(Path(tmp) / f"{name}_img{i}.png", w, h, seed=i)
        views.append(R.View(f"{i:02d}", w, h, K, look_at(eye, target), img))
    res = R.Result(
        wTh=wTh, hand=hand_w.transformed(hTw), object=obj_w.transformed(hTw), id=name,
        hand_params={"model": "builtin", "global_orient": go.tolist(), "hand_pose": hp.tolist(),
                     "betas": betas.tolist(), "transl": transl.tolist()} if params else None,
        joints_w=joints21 if joints else None,
        hand_material={"base_color": [0.8, 0.5, 0.4], "roughness": 0.5},
        object_category="box", views=views,
        per_view=[R.PerView("00", hand=hand_w.transformed(hTw)), R.PerView("01", object=obj_w.transformed(hTw))]
        if per_view else [],
        source={"kind": "test"}, timings={"total_s": 0.1},
    )
    out = R.write_result(res, Path(tmp) / name)
    return out, res


def write_ply(path, vertices, faces, binary=True, colors=None):
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int32)
    head = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", f"element vertex {len(v)}",
            "property float x", "property float y", "property float z"]
    if colors is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode())
        if binary:
            if colors is None:
                fh.write(v.astype("<f4").tobytes())
            else:
                dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
                a = np.empty(len(v), dt)
                a["x"], a["y"], a["z"] = v.T
                a["r"], a["g"], a["b"] = np.asarray(colors, np.uint8).T
                fh.write(a.tobytes())
            for tri in f:
                fh.write(np.uint8(3).tobytes() + tri.astype("<i4").tobytes())
        else:
            for i, p in enumerate(v):
                extra = "" if colors is None else " " + " ".join(str(int(c)) for c in colors[i])
                fh.write(f"{p[0]} {p[1]} {p[2]}{extra}\n".encode())
            for tri in f:
                fh.write(f"3 {tri[0]} {tri[1]} {tri[2]}\n".encode())


def make_frame(tmp, res=None):
    """A frame folder in the documented dataset layout (docs/dataset-format.md) built from a
    generated result: scene.json (SceneSpec), meshes/*.ply (world), views/NN/{camera.json, rgb.png}."""
    from hoi_core.scene import spec

    if res is None:
        _, res = make_result(tmp, name="src", per_view=False, colors=False)
    frame = Path(tmp) / "dataset" / "frames" / "000007"
    (frame / "meshes").mkdir(parents=True)
    write_ply(frame / "meshes" / "hand.ply", res.mesh_w("hand").vertices, res.hand.faces, binary=True)
    write_ply(frame / "meshes" / "object.ply", res.mesh_w("object").vertices, res.object.faces, binary=False)
    joints_h = (res.joints_w - res.wTh[:3, 3]) @ res.wTh[:3, :3]
    p = res.hand_params
    scene = {
        "version": 1, "id": "000007", "seed": 7,
        "hand": {"model": "builtin", "side": "right", "global_orient": p["global_orient"],
                 "hand_pose": p["hand_pose"], "betas": p["betas"], "transl": p["transl"],
                 "mesh": "../../plan/000007/hand.npz", "wTh": res.wTh.tolist(), "joints_h": joints_h.tolist(),
                 "material": spec.default_material((0.7, 0.45, 0.35))},
        "object": {"category": "box", "id": "box-0", "mesh": "../../plan/000007/object.npz",
                   "wTo": np.eye(4).tolist(), "material": spec.default_material((0.2, 0.4, 0.8))},
        "distractors": [], "table": None, "lights": [], "world": {"color": [1, 1, 1], "strength": 1.0},
        "cameras": [{"name": v.name, "width": v.width, "height": v.height, "K": v.K.tolist(),
                     "cTw": v.cTw.tolist()} for v in res.views],
        "render": {"samples": 8, "denoise": False, "seed": 7},
    }
    (frame / "scene.json").write_text(json.dumps(scene))
    for v in res.views:
        d = frame / "views" / v.name
        d.mkdir(parents=True)
        (d / "camera.json").write_text(json.dumps({"K": v.K.tolist(), "cTw": v.cTw.tolist(),
                                                   "width": v.width, "height": v.height, "name": v.name}))
        write_png(d / "rgb.png", v.width, v.height)
    return frame, res
