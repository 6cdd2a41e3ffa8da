"""The built-in hand in plain numpy: build the arrays and pose them (no torch, scipy or trimesh).

Used by the Blender add-on and the renderer, and by :class:`hoi_core.hand.HandModel`, which
holds exactly these arrays (so both give the same vertices to 1e-5).

    arrays = builtin_arrays("right")
    verts, joints21 = forward_numpy(arrays, global_orient, hand_pose, betas, transl)

Arrays (right hand; the left hand is the mirror image y -> -y, faces reversed):
``template`` (V,3) rest vertices, ``faces`` (F,3) int64, ``weights`` (V,16) LBS weights,
``joints_template`` (16,3), ``joint_shapedirs`` (16,3,10), ``parents`` (16,), ``shapedirs``
(V,3,10), ``tips`` (5,) fingertip vertex indices (thumb, index, middle, ring, pinky),
``side`` ("right"/"left"). MANO arrays (from :mod:`hoi_core.hand.mano`) add ``posedirs``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hoi_core.geometry.transforms import rodrigues  # noqa: F401  (re-exported: numpy_hand.rodrigues)
from hoi_core.hand import skeleton

DATA = Path(__file__).with_name("data") / "builtin_right.npz"
WEIGHT_FALLOFF = 0.0035  # metres: softmax temperature of the part distances
N_BETAS = 10
# what each shape parameter does (one standard deviation; +-3 stays within adult proportions)
BETA_NAMES = (
    "size (6%)", "palm width (7%)", "palm length (6%)", "finger length (6%)",
    "thumb length (7%)", "palm thickness (8%)", "index vs ring length (4%)",
    "pinky length (7%)", "finger girth (7%)", "palm vs finger proportion (5%)",
)
MIRROR = np.diag([1.0, -1.0, 1.0])

_CACHE: dict = {}


WEIGHT_SMOOTHING = 8  # iterations of surface (geodesic) diffusion of the weights


def _weights(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Smooth LBS weights from the distances to the analytic parts (softmax falloff).

    A vertex is assigned to its nearest part; it may then only be influenced by the parts of its
    own finger and the palm (the palm by all parts), so neighbouring fingers never drag each other
    through the air. The weights are then diffused a few steps over the surface (neighbour
    averaging), which blends them only along the skin: across the webs between fingers and
    around the joints.
    """
    d = np.maximum(skeleton.part_sdfs(V), 0.0)
    label = np.argmin(d, axis=1)
    allowed = np.zeros((16, 16), dtype=bool)
    allowed[0] = True
    for idx in skeleton.FINGERS.values():
        for j in idx:
            allowed[j, list(idx)] = True
            allowed[j, 0] = True
    logits = np.where(allowed[label], -d / WEIGHT_FALLOFF, -np.inf)
    logits -= logits.max(axis=1, keepdims=True)
    w = np.exp(logits)
    w /= w.sum(axis=1, keepdims=True)
    # uniform-Laplacian diffusion over the mesh edges
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    deg = np.bincount(e[:, 0], minlength=len(V)).astype(np.float64)
    for _ in range(WEIGHT_SMOOTHING):
        acc = np.zeros_like(w)
        np.add.at(acc, e[:, 0], w[e[:, 1]])
        w = 0.5 * w + 0.5 * acc / deg[:, None]
    w[w < 1e-4] = 0.0
    return w / w.sum(axis=1, keepdims=True)


def _shape_maps():
    """Per shape parameter k and part j a linear map A[k, j] (3x3) deforming that part."""
    D = skeleton.bone_directions()
    A = np.zeros((N_BETAS, 16, 3, 3))
    dd = np.einsum("ji,jk->jik", D, D)
    radial = np.eye(3)[None] - dd
    fingers4 = [j for n in ("index", "middle", "ring", "pinky") for j in skeleton.FINGERS[n]]
    thumb = list(skeleton.FINGERS["thumb"])
    A[0] = 0.06 * np.eye(3)
    A[1, 0] = np.diag([0.0, 0.07, 0.0])
    A[2, 0] = np.diag([0.06, 0.0, 0.0])
    A[3, fingers4] = 0.06 * dd[fingers4]
    A[4, thumb] = 0.07 * dd[thumb]
    A[5, 0] = np.diag([0.0, 0.0, 0.08])
    A[6, list(skeleton.FINGERS["index"])] = 0.04 * dd[list(skeleton.FINGERS["index"])]
    A[6, list(skeleton.FINGERS["ring"])] = -0.04 * dd[list(skeleton.FINGERS["ring"])]
    A[7, list(skeleton.FINGERS["pinky"])] = 0.07 * dd[list(skeleton.FINGERS["pinky"])]
    A[8, fingers4 + thumb] = 0.07 * radial[fingers4 + thumb]
    A[9, 0] = np.diag([0.05, 0.0, 0.0])
    A[9, fingers4] = -0.05 * dd[fingers4]
    return A


def _shapedirs(V, W, J, parents):
    """Vertex (V,3,10) and joint (16,3,10) shape directions from the per-part linear maps.

    A joint moves with its parent part (so the skeleton stays connected); a vertex moves with the
    weighted blend of its parts' maps (so the surface stays smooth).
    """
    A = _shape_maps()
    dJ = np.zeros((N_BETAS, 16, 3))
    for j in range(1, 16):
        p = parents[j]
        dJ[:, j] = dJ[:, p] + np.einsum("kab,b->ka", A[:, p], J[j] - J[p])
    rel = V[:, None, :] - J[None, :, :]                      # (V,16,3)
    per_part = dJ[:, None] + np.einsum("kjab,vjb->kvja", A, rel)  # (K,V,16,3)
    dv = np.einsum("vj,kvja->vak", W, per_part)
    return dv, np.transpose(dJ, (1, 2, 0))


def _tips(V, label_weights):
    J, tips = skeleton.rest_joints()
    D = skeleton.bone_directions()
    out = []
    for name in skeleton.TIP_ORDER:
        j = skeleton.FINGERS[name][2]
        cand = np.nonzero(label_weights[:, j] > 0.5)[0]
        out.append(cand[np.argmax((V[cand] - J[j]) @ D[j])])
    return np.array(out, dtype=np.int64)


def _build_right() -> dict:
    with np.load(DATA) as z:
        V = z["vertices"].astype(np.float64)
        F = z["faces"].astype(np.int64)
    J, _ = skeleton.rest_joints()
    W = _weights(V, F)
    S, SJ = _shapedirs(V, W, J, skeleton.PARENTS)
    return dict(template=V, faces=F, weights=W, joints_template=J, joint_shapedirs=SJ,
                parents=skeleton.PARENTS.copy(), shapedirs=S, tips=_tips(V, W), side="right")


def mirror_arrays(arrays: dict) -> dict:
    """The mirror image (y -> -y) of a hand's arrays: right <-> left."""
    out = dict(arrays)
    out["template"] = arrays["template"] * np.array([1.0, -1.0, 1.0])
    out["joints_template"] = arrays["joints_template"] * np.array([1.0, -1.0, 1.0])
    out["shapedirs"] = arrays["shapedirs"] * np.array([1.0, -1.0, 1.0])[None, :, None]
    out["joint_shapedirs"] = arrays["joint_shapedirs"] * np.array([1.0, -1.0, 1.0])[None, :, None]
    out["faces"] = arrays["faces"][:, ::-1].copy()
    out["side"] = "left" if arrays.get("side") == "right" else "right"
    if "posedirs" in arrays and arrays["posedirs"] is not None:
        raise ValueError("mirroring a hand with pose correctives is not supported")
    return out


def builtin_arrays(side: str = "right") -> dict:
    """The built-in hand's arrays for ``side`` ("right" or "left"); read-only, cached."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")
    if side not in _CACHE:
        arr = _build_right() if side == "right" else mirror_arrays(builtin_arrays("right"))
        for v in arr.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        _CACHE[side] = arr
    return _CACHE[side]


# ---------------------------------------------------------------------------------------------

def _batch(x, n, name, B):
    if x is None:
        return None
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != n:
        raise ValueError(f"{name} must have shape (B,{n}) or ({n},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    return x


def forward_numpy(arrays: dict, global_orient=None, hand_pose=None, betas=None, transl=None):
    """Pose a hand: returns (vertices (B,V,3), joints21 (B,21,3)) in metres.

    Inputs are axis-angle ``global_orient`` (B,3), ``hand_pose`` (B,45), ``betas`` (B,10) and
    ``transl`` (B,3); any may be None (zeros). If every given input is 1-D (or none is given),
    the outputs are unbatched: (V,3), (21,3).
    """
    given = [x for x in (global_orient, hand_pose, betas, transl) if x is not None]
    unbatched = all(np.ndim(x) == 1 for x in given)
    go = _batch(global_orient, 3, "global_orient", None)
    hp = _batch(hand_pose, 45, "hand_pose", None)
    be = _batch(betas, N_BETAS, "betas", None)
    tr = _batch(transl, 3, "transl", None)
    Bs = {len(x) for x in (go, hp, be, tr) if x is not None}
    if len(Bs) > 1:
        raise ValueError(f"inputs disagree on the batch size: {sorted(Bs)}")
    B = Bs.pop() if Bs else 1
    go = np.zeros((B, 3)) if go is None else go
    hp = np.zeros((B, 45)) if hp is None else hp
    be = np.zeros((B, N_BETAS)) if be is None else be
    tr = np.zeros((B, 3)) if tr is None else tr

    T = arrays["template"]
    v = T[None] + np.einsum("vck,bk->bvc", arrays["shapedirs"], be)
    J = arrays["joints_template"][None] + np.einsum("jck,bk->bjc", arrays["joint_shapedirs"], be)
    R = rodrigues(np.concatenate([go, hp], 1).reshape(B, 16, 3))
    posedirs = arrays.get("posedirs")
    if posedirs is not None:
        feat = (R[:, 1:] - np.eye(3)).reshape(B, 135)
        v = v + np.einsum("vck,bk->bvc", posedirs, feat)
    parents = arrays["parents"]
    Rg = np.empty_like(R)
    tg = np.empty((B, 16, 3))
    Rg[:, 0] = R[:, 0]
    tg[:, 0] = J[:, 0]
    for j in range(1, 16):
        p = parents[j]
        Rg[:, j] = Rg[:, p] @ R[:, j]
        tg[:, j] = tg[:, p] + np.einsum("bij,bj->bi", Rg[:, p], J[:, j] - J[:, p])
    t_rest = tg - np.einsum("bjik,bjk->bji", Rg, J)          # transform of rest-pose points
    W = arrays["weights"]
    Rv = np.einsum("vj,bjik->bvik", W, Rg)
    tv = np.einsum("vj,bji->bvi", W, t_rest)
    verts = np.einsum("bvik,bvk->bvi", Rv, v) + tv + tr[:, None]
    joints16 = tg + tr[:, None]
    tips = verts[:, arrays["tips"]]
    joints21 = np.concatenate([joints16, tips], 1)[:, skeleton.KEYPOINTS_FROM_JOINTS_AND_TIPS]
    if unbatched:
        return verts[0], joints21[0]
    return verts, joints21
