"""Synthetic hand views for the 2D networks, by ray casting: unlimited hand poses at no render cost.

The Blender renders are exact but slow on a CPU (~7 s a view at 256², 16 samples), so the keypoint
network had seen ~100 distinct grasps and over-fitted them (docs/estimate.md). This generator makes
views of the same kind in ~0.1 s each on one core, in the project's own conventions, from the project's
own parts:

- **hand**: the articulated :class:`~hoi_core.hand.model.HandModel` (the renderer's hand), θ drawn
  from the grasp pose prior (``hand/data/grasp_pose_prior.npz``, a Gaussian of our synthesised grasps)
  or uniformly inside the joint limits, clamped to the limits; betas ~ N(0, 1) clipped to ±2; a uniformly
  random global orientation;
- **held object**: a procedural object of the training categories (ObMan's, by default), randomly
  rotated, placed on the palm side against the palm (its nearest point 0–1.5 cm from the palm
  centre), in 85 % of views; **distractors**: 0–2 more objects 6–25 cm away;
- **camera**: a random direction around the hand, 0.45–0.95 m away, 30–45° field of view, the
  hand anywhere near the image centre (the crops of the trainer find it by its mask);
- **image**: embree ray casting (:class:`~hoi_core.estimate.raycast.Raycaster`) at 2× super-sampling
  over the meshes' box, smooth-shaded Lambert + Blinn-Phong under a key and a fill light with a cast
  shadow of the key light, skin tones and noise of :func:`hoi_core.scene.appearance.skin_material`,
  objects in random colours or scikit-image pictures (the renderer's texture set), over a random
  scikit-image picture, gradient or flat background, then sRGB, sensor noise and blur.

Targets are exact: ``joints2d`` projected with the view's ``K``, the label mask (0 background,
1 hand, 2 object, 3 distractor; the renderer's classes) from the same rays. :func:`synth_bank`
returns a :class:`~hoi_core.train.views2d.ViewBank`-compatible bank, so the trainers mix it with
rendered datasets unchanged (``hoi train keypoints --synthetic N``). It is seeded: the same seed
gives the same views.
"""
from __future__ import annotations

import numpy as np

from hoi_core.errors import InputError
from hoi_core.geometry.transforms import uniform_rotation

WINDOW = 2.6                      # rays are cast over the hand's projected box × this
PALM = (0, 5, 9, 13, 17)          # manopth: wrist and the four MCPs
TIPS = (4, 8, 12, 16, 20)
BACKGROUNDS = ("coffee", "astronaut", "brick", "grass", "gravel", "chelsea", "rocket", "moon", "page",
               "coins", "retina", "hubble_deep_field", "immunohistochemistry")
OBJECT_PICTURES = ("coffee", "astronaut", "brick", "grass", "gravel", "chelsea", "rocket", "colorwheel",
                   "immunohistochemistry", "coins", "moon")

_PICTURES: dict = {}


def _picture(name: str) -> np.ndarray:
    """A scikit-image sample picture as float RGB in [0, 1] (cached)."""
    if name not in _PICTURES:
        import skimage.data
        a = np.asarray(getattr(skimage.data, name)())
        if a.ndim == 2:
            a = np.repeat(a[..., None], 3, -1)
        _PICTURES[name] = a[..., :3].astype(np.float32) / 255.0
    return _PICTURES[name]


def _resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    from PIL import Image
    u8 = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    return np.asarray(Image.fromarray(u8).resize((w, h), Image.BILINEAR), np.float32) / 255.0


def _background(rng, H: int, W: int) -> np.ndarray:
    k = rng.random()
    if k < 0.7:
        pic = _picture(str(rng.choice(BACKGROUNDS)))
        ph, pw = pic.shape[:2]
        s = rng.uniform(0.3, 1.0) * min(ph, pw)
        y0 = rng.uniform(0, ph - s)
        x0 = rng.uniform(0, pw - s)
        out = _resize(pic[int(y0):int(y0 + s), int(x0):int(x0 + s)], H, W)
        out = out * rng.uniform(0.5, 1.2, 3).astype(np.float32)
        if rng.random() < 0.5:
            out = out.mean(-1, keepdims=True) * rng.uniform(0.4, 1.1, 3).astype(np.float32)
    elif k < 0.85:
        a, b = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
        t = np.linspace(0, 1, H, dtype=np.float32)[:, None, None]
        out = np.broadcast_to(a * (1 - t) + b * t, (H, W, 3)).astype(np.float32)
    else:
        out = np.broadcast_to(rng.uniform(0.05, 0.9, 3), (H, W, 3)).astype(np.float32)
    return np.clip(out, 0, 1).astype(np.float32)


def _value_noise(p: np.ndarray, scale: float, seed: float) -> np.ndarray:
    """A cheap smooth pseudo-noise in [0, 1] of world points (N, 3) (sums of sines)."""
    q = p * scale
    n = (np.sin(q[:, 0] * 1.7 + seed) * np.sin(q[:, 1] * 2.3 + 2 * seed) + np.sin(q[:, 2] * 1.9 + 3 * seed)
         + 0.5 * np.sin((q[:, 0] + q[:, 1] - q[:, 2]) * 3.1 + seed))
    return 0.5 + n / 5.0


class _Scene:
    """The per-view union of meshes, with vertex normals and a per-part appearance."""

    def __init__(self, parts):
        from hoi_core.estimate.raycast import Raycaster
        self.rc = Raycaster([(v, f, lab) for v, f, lab, _ in parts])
        V, F = self.rc.vertices, self.rc.faces
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        vn = np.zeros_like(V)
        for k in range(3):
            np.add.at(vn, F[:, k], fn)
        self.vn = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
        self.looks = [look for _, _, _, look in parts]
        self.face_part = np.concatenate([np.full(len(f), i) for i, (_, f, _, _) in enumerate(parts)])


def _shade(scene: _Scene, K, cTw, W: int, H: int, rng, window=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear RGB (H, W, 3) of the hit pixels, the label map and a hit mask (rays cast only inside
    ``window`` = (u0, u1, v0, v1) when given)."""
    labels, depth, tri = scene.rc.render_hits(K, cTw, W, H, window)
    hit = tri >= 0
    rgb = np.zeros((H, W, 3), np.float32)
    if not hit.any():
        return rgb, labels, hit
    R, t = cTw[:3, :3], cTw[:3, 3]
    vv, uu = np.nonzero(hit)
    z = depth[hit].astype(np.float64)
    pc = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0] * z, (vv + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
    pw = (pc - t) @ R                             # world points
    ti = tri[hit]
    V, F = scene.rc.vertices, scene.rc.faces
    a, b, c = V[F[ti, 0]], V[F[ti, 1]], V[F[ti, 2]]
    # barycentric coordinates of the hit points → smooth normals
    v0, v1, v2 = b - a, c - a, pw - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 ** 2) > 1e-20, d00 * d11 - d01 ** 2, 1e-20)
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    wa = 1 - wb - wc
    n = wa[:, None] * scene.vn[F[ti, 0]] + wb[:, None] * scene.vn[F[ti, 1]] + wc[:, None] * scene.vn[F[ti, 2]]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cam = -R.T @ t
    view = cam - pw
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    flip = (n * view).sum(1) < 0
    n[flip] *= -1
    # lights, in the camera's frame of reference: a key light from the camera's side, a fill
    up = -R[1]                                    # image up in world
    right = R[0]
    fwd = R[2]
    key = -fwd * rng.uniform(0.3, 1.0) + up * rng.uniform(-0.2, 1.0) + right * rng.uniform(-1, 1)
    key /= np.linalg.norm(key)
    fill = -fwd + right * rng.uniform(-1, 1) + up * rng.uniform(-1, 1)
    fill /= np.linalg.norm(fill)
    I_key, I_fill, amb = rng.uniform(0.6, 1.4), rng.uniform(0.1, 0.5), rng.uniform(0.1, 0.45)
    # cast shadow of the key light
    lit = np.ones(len(pw), bool)
    if rng.random() < 0.8:
        o = pw + n * 1e-4
        lit = ~scene.rc.occluded(o, np.broadcast_to(key, o.shape))
    part = scene.face_part[ti]
    albedo = np.zeros((len(pw), 3))
    rough = np.zeros(len(pw))
    for i, look in enumerate(scene.looks):
        s = part == i
        if not s.any():
            continue
        rough[s] = look["roughness"]
        base = np.asarray(look["base"], np.float64)
        if look["kind"] == "noise":
            w = _value_noise(pw[s], look["scale"], look["seed"])[:, None]
            albedo[s] = base * (1 - w) + np.asarray(look["color2"]) * w
        elif look["kind"] == "picture":
            pic = _picture(look["picture"])
            ph, pwid = pic.shape[:2]
            q = pw[s] @ look["axes"].T * look["scale"]
            iy = (np.mod(q[:, 1], 1.0) * (ph - 1)).astype(int)
            ix = (np.mod(q[:, 0], 1.0) * (pwid - 1)).astype(int)
            albedo[s] = pic[iy, ix] ** 2.2 * base * 1.5
        elif look["kind"] == "checker":
            q = np.floor(pw[s] * look["scale"]).sum(1) % 2
            albedo[s] = np.where(q[:, None] > 0, base, np.asarray(look["color2"]))
        else:
            albedo[s] = base
    ndl = np.clip(n @ key, 0, None) * lit
    ndf = np.clip(n @ fill, 0, None)
    hvec = key + view
    hvec /= np.maximum(np.linalg.norm(hvec, axis=1, keepdims=True), 1e-12)
    shin = 2.0 / np.maximum(rough, 0.05) ** 2
    spec = (np.clip((n * hvec).sum(1), 0, None) ** shin) * lit * (1 - rough) * 0.5
    col = albedo * (amb + I_key * ndl[:, None] + I_fill * ndf[:, None]) + (I_key * spec)[:, None]
    rgb[hit] = col.astype(np.float32)
    return rgb, labels, hit


def _look(rng, kind: str) -> dict:
    from hoi_core.scene.appearance import _random_color, skin_material
    if kind == "hand":
        m = skin_material(rng)
        return {"kind": "noise", "base": m["base_color"], "color2": m["texture"]["color2"],
                "scale": m["texture"]["scale"], "seed": float(rng.uniform(0, 100)), "roughness": m["roughness"]}
    k = rng.choice(["flat", "noise", "checker", "picture"], p=[0.3, 0.15, 0.15, 0.4])
    base = _random_color(rng)
    out = {"kind": str(k), "base": base, "color2": _random_color(rng), "roughness": float(rng.uniform(0.15, 0.85)),
           "scale": float(rng.uniform(20, 80) if k != "picture" else rng.uniform(3, 12)),
           "seed": float(rng.uniform(0, 100))}
    if k == "picture":
        from hoi_core.geometry.transforms import random_rotation
        out["picture"] = str(rng.choice(OBJECT_PICTURES))
        out["axes"] = random_rotation(rng, 3.0)[:2]
        out["base"] = np.clip(rng.uniform(0.6, 1.0, 3), 0, 1)
    return out


class SynthViews:
    """A seeded generator of synthetic views; :meth:`view` makes one, :func:`synth_bank` many."""

    def __init__(self, seed: int = 0, size: int = 256, side: str = "right", categories=None,
                 objects_per_category: int = 3, prior_prob: float = 0.7):
        import torch

        from hoi_core.hand.model import HandModel
        from hoi_core.objects import OBMAN_CATEGORIES, sample_object
        if side not in ("right", "left"):
            raise InputError(f"synthetic views: side must be 'right' or 'left', got {side!r}")
        if int(size) != size or size < 32:
            raise InputError(f"synthetic views: size must be an integer ≥ 32, got {size!r}")
        self.size = int(size)
        self.side = side
        self.rng = np.random.default_rng(seed)
        self.hand = HandModel.builtin(side, dtype=torch.float64)
        self.faces = np.asarray(self.hand.faces, np.int64)
        cats = tuple(categories or OBMAN_CATEGORIES)
        self.objects = [sample_object(c, np.random.default_rng([seed, i, j]))
                        for i, c in enumerate(cats) for j in range(objects_per_category)]
        from hoi_core.estimate.handfit import GraspPosePrior
        prior = GraspPosePrior.shipped()       # right-hand convention, mirrored for left hands below
        self.prior_mean = np.asarray(prior.mean, np.float64)
        self.prior_L = np.linalg.cholesky(np.asarray(prior.cov, np.float64) + 1e-9 * np.eye(45))
        self.prior_prob = prior_prob

    def _pose(self):
        import torch

        from hoi_core.hand import limits
        rng = self.rng
        if rng.random() < self.prior_prob:
            th = self.prior_mean + self.prior_L @ rng.normal(size=45) * rng.uniform(0.5, 1.5)
            if self.side == "left":
                th = limits.mirror_pose(th)
        else:
            th = limits.sample_pose(rng, 1, self.side, scale=rng.uniform(0.3, 1.0))[0]
        th = limits.clamp(th, self.side)
        betas = np.clip(rng.normal(size=10), -2, 2)
        from scipy.spatial.transform import Rotation
        aa = Rotation.from_matrix(uniform_rotation(rng)).as_rotvec()
        out = self.hand(global_orient=torch.tensor(aa[None]), hand_pose=torch.tensor(th[None]),
                        betas=torch.tensor(betas[None]))
        return out.vertices[0].numpy(), out.joints[0].numpy()

    def view(self):
        """One view: (rgb (S, S, 3) uint8, mask (S, S) uint8, joints2d (21, 2) float32, in_image (21,))."""
        rng = self.rng
        S = self.size
        verts, joints = self._pose()
        faces = self.faces
        c = joints[list(PALM)].mean(0)
        nrm = np.cross(joints[5] - joints[0], joints[17] - joints[0])
        nrm /= np.linalg.norm(nrm)
        if np.dot(joints[list(TIPS)].mean(0) - c, nrm) < 0:
            nrm = -nrm
        parts = [(verts, faces, 1, _look(rng, "hand"))]
        if rng.random() < 0.85:
            ob = self.objects[rng.integers(len(self.objects))]
            Ro = uniform_rotation(rng)
            v = (ob.vertices - ob.vertices.mean(0)) @ Ro.T * rng.uniform(0.8, 1.2)
            h = float(np.max(-(v @ nrm)))
            v = v + c + nrm * (h + rng.uniform(0.0, 0.015))
            parts.append((v, ob.faces, 2, _look(rng, "object")))
        for _ in range(int(rng.integers(0, 3))):
            ob = self.objects[rng.integers(len(self.objects))]
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            v = (ob.vertices - ob.vertices.mean(0)) @ uniform_rotation(rng).T + c + d * rng.uniform(0.06, 0.25)
            parts.append((v, ob.faces, 3, _look(rng, "object")))
        scene = _Scene(parts)
        # camera
        from hoi_core.geometry.transforms import look_at_cTw
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        eye = c + d * rng.uniform(0.45, 0.95)
        up = rng.normal(size=3)
        cTw = look_at_cTw(eye, c + rng.normal(size=3) * 0.02, up=up)
        f = S / (2 * np.tan(np.radians(rng.uniform(30, 45)) / 2))
        off = rng.uniform(-0.2, 0.2, 2) * S
        K = np.array([[f, 0, S / 2 + off[0]], [0, f, S / 2 + off[1]], [0, 0, 1.0]])
        # 2× super-sampling: the same camera at twice the pixel density
        K2 = K.copy()
        K2[:2] *= 2
        # rays only around the hand: its projected box × WINDOW (what any training crop can see)
        ph = verts @ cTw[:3, :3].T + cTw[:3, 3]
        if np.all(ph[:, 2] > 1e-6):
            hu = ph[:, 0] / ph[:, 2] * K2[0, 0] + K2[0, 2]
            hv = ph[:, 1] / ph[:, 2] * K2[1, 1] + K2[1, 2]
            cu, cv = 0.5 * (hu.min() + hu.max()), 0.5 * (hv.min() + hv.max())
            half = 0.5 * WINDOW * max(hu.max() - hu.min(), hv.max() - hv.min())
            window = (cu - half, cu + half + 1, cv - half, cv + half + 1)
        else:
            window = None
        rgb2, lab2, hit2 = _shade(scene, K2, cTw, 2 * S, 2 * S, rng, window)
        bg = _background(rng, S, S)
        if rng.random() < 0.4:
            from scipy.ndimage import gaussian_filter
            bg = gaussian_filter(bg, (rng.uniform(0.5, 2.5),) * 2 + (0,))
        lin_bg = bg ** 2.2
        bg2 = np.repeat(np.repeat(lin_bg, 2, 0), 2, 1)
        img2 = np.where(hit2[..., None], rgb2, bg2)
        img = img2.reshape(S, 2, S, 2, 3).mean((1, 3))
        img = np.clip(img, 0, 1) ** (1 / 2.2)
        img = img + rng.normal(0, rng.uniform(0.0, 0.04), img.shape)
        labels = lab2[::2, ::2].copy()              # the top-left sample of each pixel's 2×2
        pc = joints @ cTw[:3, :3].T + cTw[:3, 3]
        uv = (pc[:, :2] / pc[:, 2:3]) * [K[0, 0], K[1, 1]] + K[:2, 2]
        inimg = (pc[:, 2] > 0) & (uv >= 0).all(1) & (uv < S).all(1)
        return (np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8), labels, uv.astype(np.float32), inimg)


class SynthBank:
    """A :class:`~hoi_core.train.views2d.ViewBank`-compatible bank of synthetic views."""

    def __init__(self, rgb, mask, joints2d, in_image):
        self.rgb, self.mask, self.joints2d, self.in_image = rgb, mask, joints2d, in_image
        from hoi_core.train.views2d import hand_targets
        n, H, W = mask.shape
        self.size = (H, W)
        self.names = [f"synthetic/{k:06d}" for k in range(n)]
        self.boxes, self.visible = hand_targets(mask, joints2d, in_image)

    def __len__(self):
        return len(self.rgb)


def synth_bank(n: int, seed: int = 0, size: int = 256, side: str = "right", categories=None,
               progress=None) -> SynthBank:
    """``n`` synthetic views (see the module doc) as a bank for the 2D trainers."""
    if int(n) != n or n < 1:
        raise InputError(f"--synthetic {n!r}: the number of synthetic views must be a positive integer")
    gen = SynthViews(seed, size, side, categories)
    rgb = np.zeros((n, size, size, 3), np.uint8)
    mask = np.zeros((n, size, size), np.uint8)
    j2d = np.zeros((n, 21, 2), np.float32)
    inimg = np.zeros((n, 21), bool)
    for k in range(int(n)):
        rgb[k], mask[k], j2d[k], inimg[k] = gen.view()
        if progress is not None:
            progress(k + 1)
    return SynthBank(rgb, mask, j2d, inimg)


def save_bank(bank: SynthBank, path) -> None:
    """Write a bank to one ``.npz`` (atomically), to reuse across training runs."""
    import io

    from hoi_core.atomic import open_write
    buf = io.BytesIO()
    np.savez(buf, rgb=bank.rgb, mask=bank.mask, joints2d=bank.joints2d, in_image=bank.in_image)
    with open_write(path, "wb") as f:
        f.write(buf.getvalue())


def load_bank(paths) -> SynthBank:
    """Read and join banks written by :func:`save_bank` (one path or several)."""
    import os
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    parts = []
    for p in paths:
        try:
            with np.load(p, allow_pickle=False) as z:
                parts.append({k: z[k] for k in ("rgb", "mask", "joints2d", "in_image")})
        except (OSError, KeyError, ValueError) as e:
            raise InputError(f"{p}: not a synthetic view bank ({e})") from None
    sizes = {q["rgb"].shape[1:3] for q in parts}
    if len(sizes) != 1:
        raise InputError(f"synthetic banks of different image sizes: {sorted(sizes)}")
    return SynthBank(*(np.concatenate([q[k] for q in parts]) for k in ("rgb", "mask", "joints2d", "in_image")))
