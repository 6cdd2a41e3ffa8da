"""Initial grasp candidates (:func:`initial_candidates`: the *wrap* and *support* families) and
their pre-closing grid search (:func:`preclose`), object frame ``o``, metres."""
from __future__ import annotations

import math

import numpy as np
import torch

from hoi_core.grasp.proxy import HandZones
from hoi_core.grasp.sdf_grid import ObjectSDF
from hoi_core.hand import limits as hand_limits
from hoi_core.hand.poses import PRESETS

INIT_PRESETS = ("power", "tripod", "pinch", "spread")


def _rotmat_to_axis_angle(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _axis_angle_to_rotmat(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(r).as_matrix()


def _random_perp(n: np.ndarray, rng) -> np.ndarray:
    a = rng.normal(size=3)
    a -= n * (a @ n)
    return a / (np.linalg.norm(a) + 1e-12)


def _frame(x_dir: np.ndarray, z_dir: np.ndarray) -> np.ndarray:
    """Rotation whose columns are the hand axes: +z along ``z_dir``, +x along ``x_dir`` made
    orthogonal to it."""
    z = z_dir / np.linalg.norm(z_dir)
    x = x_dir - z * (x_dir @ z)
    x = x / (np.linalg.norm(x) + 1e-12)
    return np.stack([x, np.cross(z, x), z], 1)


def initial_candidates(obj_v, obj_f, zones: HandZones, model, B: int, rng: np.random.Generator,
                       side: str, support_frac: float = 0.4, gravity=(0.0, 0.0, -1.0)):
    """B initial (global_orient, transl, hand_pose, preset name, approach normal, family).

    Two families:

    - ``"wrap"``: an area-weighted surface point (upward-facing preferred: the table is under the
      object) with the palm put along the normal facing the object, the fingers across the longest
      principal axis (most often for elongated objects, else a random roll), presets in turn;
    - ``"support"`` (a fraction ``support_frac``): the palm under the object, facing against
      gravity (tilted up to ~25°), at a downward-facing surface point near the vertical through the
      centre of mass, fingers across (or along) the horizontal principal axis, the power preset.
      The object then rests on the palm and the curled fingers wrap its sides, which holds flat,
      round and open objects (phones, remotes, balls, bowls, jars) that slide out of a side grasp
      held by friction only.
    """
    import trimesh

    m = trimesh.Trimesh(obj_v, obj_f, process=False)
    g = np.asarray(gravity, np.float64)
    g = g / np.linalg.norm(g)
    n_sup = round(B * support_frac)
    n_wrap = B - n_sup
    pts, fi = trimesh.sample.sample_surface(m, max(B, 1) * 8, seed=int(rng.integers(2**31)))
    normals = m.face_normals[fi]
    c = obj_v.mean(0)
    try:
        com = np.asarray(m.center_mass) if m.is_volume else c
    except Exception:  # noqa: BLE001 - a degenerate mesh: the vertex mean will do
        com = c
    evals, evecs = np.linalg.eigh(np.cov((obj_v - c).T))
    long_axis = evecs[:, -1]
    elong = evals[-1] / max(evals[-2], 1e-12)
    # horizontal principal axis (for the support family)
    cov_h = np.cov((obj_v - c).T)
    P = np.eye(3) - np.outer(g, g)
    ev_h, evec_h = np.linalg.eigh(P @ cov_h @ P)
    long_h = evec_h[:, -1]
    elong_h = ev_h[-1] / max(ev_h[-2], 1e-12)
    go, tr, names, nrms, fam = [], [], [], [], []
    # --- wrap family: prefer points the hand can reach from above/side (not table-side)
    ok = normals @ (-g) > -0.5
    order = np.concatenate([np.nonzero(ok)[0], np.nonzero(~ok)[0]])
    wp, wn = pts[order][:max(n_wrap, 1) * 2], normals[order][:max(n_wrap, 1) * 2]
    pick = rng.choice(len(wp), size=n_wrap, replace=len(wp) < n_wrap) if n_wrap else []
    for k, b in enumerate(pick):
        nrm = wn[b]
        if rng.uniform() < (0.75 if elong > 1.5 else 0.3):
            f = np.cross(long_axis, nrm)  # fingers across the long axis
            if np.linalg.norm(f) < 0.3:
                f = _random_perp(nrm, rng)
            f = f / np.linalg.norm(f) * (1 if rng.uniform() < 0.5 else -1)
            ang = rng.normal(0, 0.25)  # jitter about the normal
            f = f * math.cos(ang) + np.cross(nrm, f) * math.sin(ang)
        else:
            f = _random_perp(nrm, rng)
        R = _frame(f, nrm)  # back of the hand away from the object: the palm (-z) faces it
        name = INIT_PRESETS[k % len(INIT_PRESETS)]
        target = wp[b] + nrm * rng.uniform(0.012, 0.03)
        go.append(R), tr.append(target), nrms.append(nrm), names.append(name), fam.append("wrap")
    # --- support family: downward-facing points near the vertical through the centre of mass
    if n_sup:
        down = normals @ g > 0.3
        if not down.any():
            down = normals @ g > -0.2
        dp, dn = pts[down], normals[down]
        if len(dp) == 0:
            dp, dn = pts, normals
        rel = dp - com
        horiz = np.linalg.norm(rel - np.outer(rel @ g, g), axis=1)
        scale = max(0.3 * float(np.sqrt(max(ev_h[-1], 1e-12))), 0.01)
        w = np.exp(-0.5 * (horiz / scale) ** 2) * np.clip(dn @ g, 0.05, None)
        pick = rng.choice(len(dp), size=n_sup, replace=True, p=w / w.sum())
        for k, b in enumerate(pick):
            # palm normal against gravity, tilted toward the surface normal and a random direction
            up = -g + 0.5 * (-dn[b] - (-g)) + rng.normal(0, 0.2, 3)
            zdir = -up  # the back of the hand points down, the palm up
            if elong_h > 1.6 and rng.uniform() < 0.8:
                f = np.cross(long_h, g) if rng.uniform() < 0.6 else long_h.copy()
            else:
                f = _random_perp(g, rng)
            f = f * (1 if rng.uniform() < 0.5 else -1)
            R = _frame(f, zdir)
            nrm = R[:, 2]  # the approach line: the palm moves along -z of the hand
            target = dp[b] + nrm * rng.uniform(0.008, 0.02)
            go.append(R), tr.append(target), nrms.append(nrm), names.append("power"), fam.append("support")
    out_go, out_tr, out_hp = [], [], []
    for R, target, name in zip(go, tr, names):
        pose = PRESETS[name].copy()
        if side == "left":
            pose = hand_limits.mirror_pose(pose)
        out_go.append(_rotmat_to_axis_angle(R))
        out_tr.append(target - R @ zones.palm_centre)
        out_hp.append(pose)
    return np.array(out_go), np.array(out_tr), np.array(out_hp), names, np.array(nrms), fam



def preclose(sdf: ObjectSDF, model, zones: HandZones, go, tr, hp, betas, normals,
             closures=(0.15, 0.29, 0.43, 0.57, 0.72, 0.86, 1.0), offsets=(-0.004, 0.0, 0.008, 0.018, 0.03)):
    """Grid search per candidate over the hand closure (the preset pose ``hp`` scaled by c) and the palm
    distance along the approach normal; keeps the combination whose contact zones are closest
    to the surface without penetrating. Returns new (transl, hand_pose)."""
    B = len(go)
    combos = [(a, d) for a in closures for d in offsets]
    K = len(combos)
    hp_all = np.concatenate([hp * c for c, _ in combos])  # hp: the full presets
    tr_all = np.concatenate([tr + normals * d for _, d in combos])
    go_all = np.tile(go, (K, 1))
    be_all = np.tile(betas, (K, 1))
    with torch.no_grad():
        V = model(global_orient=torch.tensor(go_all, dtype=torch.float32),
                  hand_pose=torch.tensor(hp_all, dtype=torch.float32),
                  betas=torch.tensor(be_all, dtype=torch.float32),
                  transl=torch.tensor(tr_all, dtype=torch.float32)).vertices
        s = sdf(V)
        tips = [ix for k, ix in zones.zones.items() if k.endswith("_tip") or k == "palm"]
        zd = torch.stack([s[:, torch.as_tensor(ix)].min(1).values for ix in tips], 1)
        cost = torch.relu(zd).sum(1) + 20.0 * torch.relu(-s - 0.001).sum(1) / 50.0
    cost = cost.view(K, B).numpy()
    best = cost.argmin(0)
    sel = best * B + np.arange(B)
    return tr_all[sel], hp_all[sel]
