"""Procedural everyday objects, one generator per category.

Every generator takes a ``numpy.random.Generator`` and returns ``(manifold, params)``: a
``manifold3d.Manifold`` (watertight and oriented by construction: solids of revolution, extrusions,
convex hulls and boolean unions/differences of those) and a dict of the sampled dimensions in metres.
:func:`hoi_core.objects.sample_object` turns that into an :class:`~hoi_core.objects.ObjectMesh`.

Object frame ``o`` (all categories): metres, +z up, the object rests in a stable pose on the plane
z = 0 (its lowest point has z = 0) and its bounding box is centred on x = y = 0. Elongated objects
(knife, remote control, banana, drill, ...) lie with their long axis along +x.

Dimensions are drawn from ranges of real products (e.g. a 330 ml can is 66 mm x 115 mm, a phone
62-78 mm x 130-165 mm x 7-10 mm, a kitchen knife 18-32 cm). The ranges are in ``RANGES`` below, so
tests and docs read the same numbers the generators use.
"""
from __future__ import annotations

import math

import manifold3d as m3d
import numpy as np

Manifold = m3d.Manifold
CrossSection = m3d.CrossSection

#: Segments around a full circle for solids of revolution and cylinders.
SEG = 48

#: Expected extents (sorted descending, metres) per category: (min, max) of the largest and of the
#: smallest extent. Used by the tests and documented in docs/objects-and-grasps.md.
RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "bottle": {"max": (0.15, 0.31), "min": (0.055, 0.095)},
    "bowl": {"max": (0.11, 0.21), "min": (0.04, 0.085)},
    "can": {"max": (0.08, 0.165), "min": (0.05, 0.085)},
    "jar": {"max": (0.07, 0.17), "min": (0.07, 0.125)},
    "knife": {"max": (0.18, 0.33), "min": (0.01, 0.02)},
    "cellphone": {"max": (0.13, 0.166), "min": (0.007, 0.0101)},
    "camera": {"max": (0.095, 0.145), "min": (0.06, 0.13)},
    "remote_control": {"max": (0.14, 0.22), "min": (0.015, 0.03)},
    "mug": {"max": (0.08, 0.15), "min": (0.07, 0.1)},
    "box": {"max": (0.06, 0.25), "min": (0.03, 0.12)},
    "ball": {"max": (0.06, 0.22), "min": (0.06, 0.22)},
    "banana": {"max": (0.13, 0.23), "min": (0.025, 0.045)},
    "drill": {"max": (0.17, 0.32), "min": (0.045, 0.075)},
    "spray_bottle": {"max": (0.17, 0.29), "min": (0.055, 0.095)},
}


# ----------------------------------------------------------------------------------------------
# small building blocks
# ----------------------------------------------------------------------------------------------
def _ccw(poly: np.ndarray) -> np.ndarray:
    """Return the polygon counter-clockwise (positive area), as manifold's Positive fill rule wants."""
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return poly if area > 0 else poly[::-1].copy()


def _dedupe(poly: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    keep = [0]
    for i in range(1, len(poly)):
        if np.linalg.norm(poly[i] - poly[keep[-1]]) > eps:
            keep.append(i)
    out = poly[keep]
    if np.linalg.norm(out[0] - out[-1]) <= eps:
        out = out[:-1]
    return out


def revolve(profile_rz, segments: int = SEG) -> Manifold:
    """Solid of revolution about +z of a closed (r, z) profile polygon (r >= 0)."""
    poly = _dedupe(np.asarray(profile_rz, dtype=np.float64))
    poly[:, 0] = np.maximum(poly[:, 0], 0.0)
    return Manifold.revolve(CrossSection([_ccw(poly)]), segments)


def rounded_rect(sx: float, sy: float, r: float, segments: int = 24) -> CrossSection:
    """Rectangle sx x sy centred on the origin with corner radius r."""
    r = min(r, 0.499 * min(sx, sy))
    core = CrossSection.square((sx - 2 * r, sy - 2 * r), center=True)
    return core.offset(r, m3d.JoinType.Round, 2.0, segments)


def chamfered_slab(sx: float, sy: float, sz: float, r: float, e: float, segments: int = 24) -> Manifold:
    """Rounded-rectangle slab (corner radius r) with edges chamfered by e, centred at the origin."""
    e = min(e, 0.45 * sz, 0.45 * min(sx, sy))
    mid = Manifold.extrude(rounded_rect(sx, sy, r, segments), sz - 2 * e).translate((0, 0, -(sz - 2 * e) / 2))
    inner = Manifold.extrude(rounded_rect(sx - 2 * e, sy - 2 * e, max(r - e, 0.3 * r), segments), sz)
    inner = inner.translate((0, 0, -sz / 2))
    return Manifold.batch_hull([mid, inner])


def cylinder_x(length: float, r0: float, r1: float | None = None, segments: int = SEG) -> Manifold:
    """Cylinder (or cone) along +x from x = 0 to x = length, axis through the origin."""
    c = Manifold.cylinder(length, r0, r0 if r1 is None else r1, segments)
    return c.rotate((0, 90, 0))


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _fillet(r_corner: float, z_corner: float, rad: float, n: int = 6, bottom: bool = True):
    """Quarter-circle points rounding the outer bottom (or top) corner at (r_corner, z_corner)."""
    pts = []
    for a in np.linspace(0, math.pi / 2, n):
        if bottom:
            pts.append((r_corner - rad + rad * math.sin(a), z_corner + rad - rad * math.cos(a)))
        else:
            pts.append((r_corner - rad + rad * math.cos(a), z_corner - rad + rad * math.sin(a)))
    return pts


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    """One draw of U(lo, hi) as a float (the shape parameters of the procedural objects)."""
    return float(rng.uniform(lo, hi))


# ----------------------------------------------------------------------------------------------
# ObMan categories
# ----------------------------------------------------------------------------------------------
def bottle(rng: np.random.Generator):
    R = _uniform(rng, 0.028, 0.045)
    H = _uniform(rng, 0.15, 0.30)
    rn = _uniform(rng, 0.011, 0.017)
    cap_h = _uniform(rng, 0.012, 0.022)
    neck_h = _uniform(rng, 0.015, 0.04)
    sh_h = _uniform(rng, 0.18, 0.32) * (H - cap_h - neck_h)
    body_h = H - cap_h - neck_h - sh_h
    f = 0.25 * R
    prof = [(0.0, 0.0)] + _fillet(R, 0.0, f, bottom=True)
    # shoulder: smooth from body radius to neck radius
    for t in np.linspace(0, 1, 12):
        prof.append((rn + (R - rn) * (1 - smoothstep(t)), body_h + t * sh_h))
    z_neck = body_h + sh_h + neck_h
    rc = rn + _uniform(rng, 0.0015, 0.004)
    prof += [(rn, z_neck), (rc, z_neck)] + _fillet(rc, H, 0.002, n=3, bottom=False) + [(0.0, H)]
    params = dict(radius=R, height=H, neck_radius=rn, cap_radius=rc, cap_height=cap_h)
    return revolve(prof), params


def bowl(rng: np.random.Generator):
    R = _uniform(rng, 0.055, 0.10)
    H = _uniform(rng, 0.04, 0.085)
    w = _uniform(rng, 0.003, 0.007)
    rb = _uniform(rng, 0.35, 0.55) * R
    zs = np.linspace(0, H, 16)
    r_out = R * np.sqrt(1 - (1 - zs / H) ** 2 * (1 - (rb / R) ** 2))
    outer = [(0.0, 0.0)] + list(zip(r_out, zs)) + [(0.0, H)]
    wb = w * 1.3
    zi = np.linspace(wb, H, 16)
    Ri, rbi = R - w, max(rb - w, 0.3 * rb)
    r_in = Ri * np.sqrt(1 - (1 - (zi - wb) / (H - wb)) ** 2 * (1 - (rbi / Ri) ** 2))
    r_in = np.minimum(r_in, np.interp(zi, zs, r_out) - 0.7 * w)
    inner = [(0.0, wb)] + list(zip(r_in, zi)) + [(Ri, H + 0.01), (0.0, H + 0.01)]
    solid = revolve(outer) - revolve(inner)
    return solid, dict(radius=R, height=H, wall=w, base_radius=rb)


def can(rng: np.random.Generator):
    R = _uniform(rng, 0.026, 0.041)
    H = _uniform(rng, 0.08, 0.16)
    c = 0.12 * R
    prof = [(0.0, 0.0), (R - c, 0.0), (R, 0.7 * c * 1.5), (R, H - 1.2 * c), (R - c, H - 0.2 * c),
            (R - c, H), (0.0, H)]
    return revolve(prof), dict(radius=R, height=H)


def jar(rng: np.random.Generator):
    R = _uniform(rng, 0.035, 0.06)
    H = _uniform(rng, 0.07, 0.165)
    rn = _uniform(rng, 0.78, 0.92) * R
    lid_h = _uniform(rng, 0.012, 0.022)
    rl = rn + _uniform(rng, 0.002, 0.004)
    sh_h = _uniform(rng, 0.06, 0.12) * H
    body_h = H - lid_h - sh_h - 0.004
    f = 0.15 * R
    prof = [(0.0, 0.0)] + _fillet(R, 0.0, f)
    for t in np.linspace(0, 1, 8):
        prof.append((rn + (R - rn) * math.cos(t * math.pi / 2), body_h + t * sh_h))
    zl = H - lid_h
    prof += [(rn, zl), (rl, zl)] + _fillet(rl, H, 0.003, n=4, bottom=False) + [(0.0, H)]
    return revolve(prof), dict(radius=R, height=H, lid_radius=rl, lid_height=lid_h)


def knife(rng: np.random.Generator):
    L = _uniform(rng, 0.18, 0.32)
    Lh = _uniform(rng, 0.38, 0.45) * L  # handle length
    Lb = L - Lh
    wb = _uniform(rng, 0.016, 0.04)  # blade width
    tb = _uniform(rng, 0.002, 0.003)  # blade thickness
    wh = _uniform(rng, 0.018, 0.026)  # handle width
    th = _uniform(rng, 0.012, 0.017)  # handle thickness
    tang = 0.6 * Lh
    # blade outline in x-y (x from the handle end of the blade to the tip), spine at y=+wb/2
    spine = [(-tang, wb / 2 * 0.6), (0.0, wb / 2)]
    for t in np.linspace(0, 1, 10):
        x = 0.65 * Lb + t * 0.35 * Lb
        spine.append((x, wb / 2 - (0.2 * wb) * smoothstep(t) ** 1.5))
    tip_y = wb / 2 - 0.2 * wb
    edge = []
    for t in np.linspace(0, 1, 14)[1:]:
        x = Lb - t * 0.6 * Lb
        # edge rises from -wb/2 to the tip along a smooth belly
        edge.append((x, tip_y - (wb - 0.2 * wb) * (1 - (1 - t) ** 2.2)))
    edge += [(0.0, -wb / 2), (-tang, -wb / 2 * 0.6)]
    outline = np.array(spine + edge)
    blade = Manifold.extrude(CrossSection([_ccw(_dedupe(outline))]), tb).translate((0, 0, -tb / 2))
    # handle: rounded cross-section (y-z) extruded along x
    hcs = rounded_rect(th, wh, 0.45 * th, 20)
    handle = Manifold.extrude(hcs, Lh).rotate((0, 90, 0)).translate((-Lh, 0, 0))
    # rotate((0,90,0)) maps local z to +x and local x (the thickness) to -z
    bolster = chamfered_slab(0.008, wh * 1.08, th * 1.05, 0.002, 0.001).translate((-0.002, 0, 0))
    solid = Manifold.batch_boolean([blade, handle, bolster], m3d.OpType.Add)
    return solid, dict(length=L, handle_length=Lh, blade_width=wb, blade_thickness=tb,
                       handle_width=wh, handle_thickness=th)


def cellphone(rng: np.random.Generator):
    ly = _uniform(rng, 0.13, 0.165)
    wx = _uniform(rng, 0.062, 0.078)
    t = _uniform(rng, 0.007, 0.010)
    r = _uniform(rng, 0.006, 0.012)
    solid = chamfered_slab(ly, wx, t, r, 0.35 * t)
    return solid, dict(length=ly, width=wx, thickness=t, corner_radius=r)


def camera(rng: np.random.Generator):
    W = _uniform(rng, 0.095, 0.14)  # along x
    D = _uniform(rng, 0.035, 0.055)  # along y (lens points to -y)
    H = _uniform(rng, 0.06, 0.095)  # along z
    body = chamfered_slab(W, D, H, 0.008, 0.004)
    parts = [body]
    rl = _uniform(rng, 0.6, 0.85) * min(H, W) / 2 * 0.75
    ll = _uniform(rng, 0.02, 0.07)
    lx = _uniform(rng, -0.12, 0.05) * W
    lens = Manifold.cylinder(ll, rl, rl * 0.95, SEG).rotate((90, 0, 0)).translate((lx, -D / 2 + 0.002, -0.04 * H))
    ring = Manifold.cylinder(0.006, rl * 1.08, rl * 1.08, SEG).rotate((90, 0, 0))
    ring = ring.translate((lx, -D / 2 - ll + 0.006, -0.04 * H))
    grip_w = _uniform(rng, 0.018, 0.028)
    grip = chamfered_slab(grip_w, 0.016, H * 0.9, 0.006, 0.004).translate((W / 2 - grip_w / 2 - 0.004, -D / 2 - 0.004, -0.03 * H))
    button = Manifold.cylinder(0.004, 0.005, 0.005, 20).translate((W / 2 - grip_w / 2 - 0.004, -D / 2 + 0.006, H / 2 - 0.001))
    parts += [lens, ring, grip, button]
    if rng.uniform() < 0.5:  # DSLR-like viewfinder hump
        hump = chamfered_slab(0.045, D * 0.75, 0.03, 0.004, 0.006).translate((lx, 0.0, H / 2 + 0.006))
        parts.append(hump)
    solid = Manifold.batch_boolean(parts, m3d.OpType.Add)
    return solid, dict(width=W, depth=D, height=H, lens_radius=rl, lens_length=ll)


def remote_control(rng: np.random.Generator):
    L = _uniform(rng, 0.14, 0.21)
    W = _uniform(rng, 0.035, 0.055)
    T = _uniform(rng, 0.014, 0.024)
    body = chamfered_slab(L, W, T, 0.4 * W, 0.3 * T)
    parts = [body]
    nb = int(rng.integers(3, 7))
    xs = np.linspace(-0.3 * L, 0.35 * L, nb)
    for x in xs:
        parts.append(Manifold.cylinder(0.003, 0.0045, 0.004, 16).translate((float(x), 0.0, T / 2 - 0.001)))
    solid = Manifold.batch_boolean(parts, m3d.OpType.Add)
    return solid, dict(length=L, width=W, thickness=T, buttons=nb)


# ----------------------------------------------------------------------------------------------
# unseen categories
# ----------------------------------------------------------------------------------------------
def mug(rng: np.random.Generator):
    R = _uniform(rng, 0.034, 0.048)
    H = _uniform(rng, 0.075, 0.115)
    w = _uniform(rng, 0.003, 0.005)
    f = 0.15 * R
    outer = [(0.0, 0.0)] + _fillet(R, 0.0, f) + [(R, H), (0.0, H)]
    inner = [(0.0, 1.5 * w), (R - w, 1.5 * w), (R - w, H + 0.01), (0.0, H + 0.01)]
    cup = revolve(outer) - revolve(inner)
    # handle: an elliptical tube along a half-ellipse arc in the x-z plane on the +x side
    hr = _uniform(rng, 0.3, 0.42) * H  # arc half height
    ho = _uniform(rng, 0.02, 0.032)  # how far it sticks out
    ta, tb = _uniform(rng, 0.004, 0.006), _uniform(rng, 0.006, 0.009)  # tube semi-axes (x-z plane normal, y)
    zc = 0.52 * H
    n = 24
    rings = []
    for i, a in enumerate(np.linspace(-math.pi / 2 - 0.35, math.pi / 2 + 0.35, n)):
        cx = R - 0.6 * w + ho * math.cos(a) + 0.004
        cz = zc + hr * math.sin(a)
        rings.append((cx, cz))
    pieces = []
    for (x0, z0), (x1, z1) in zip(rings[:-1], rings[1:]):
        s0 = Manifold.sphere(1.0, 12).scale((ta, tb, ta)).translate((x0, 0, z0))
        s1 = Manifold.sphere(1.0, 12).scale((ta, tb, ta)).translate((x1, 0, z1))
        pieces.append(Manifold.batch_hull([s0, s1]))
    handle = Manifold.batch_boolean(pieces, m3d.OpType.Add)
    # keep the handle out of the cavity
    handle = handle - revolve(inner)
    solid = cup + handle
    return solid, dict(radius=R, height=H, wall=w, handle_reach=ho)


def box(rng: np.random.Generator):
    dims = sorted([_uniform(rng, 0.06, 0.25), _uniform(rng, 0.04, 0.15), _uniform(rng, 0.03, 0.12)], reverse=True)
    a, b, c = dims
    # lie on the largest face most of the time, stand up sometimes (cereal box)
    if rng.uniform() < 0.3:
        sx, sy, sz = b, c, a
    else:
        sx, sy, sz = a, b, c
    r = _uniform(rng, 0.001, 0.004)
    solid = chamfered_slab(sx, sy, sz, r, r)
    return solid, dict(size=[sx, sy, sz])


def ball(rng: np.random.Generator):
    r = _uniform(rng, 0.03, 0.11)
    return Manifold.sphere(r, 40), dict(radius=r)


def banana(rng: np.random.Generator):
    L = _uniform(rng, 0.15, 0.23)  # arc length
    r0 = _uniform(rng, 0.0135, 0.021)
    bend = _uniform(rng, 0.6, 1.1)  # total bend angle (rad)
    Rb = L / bend
    th = np.linspace(0, 2 * math.pi, 28, endpoint=False)
    rr = r0 * (1 + 0.07 * np.cos(5 * th))
    cs = CrossSection([np.stack([rr * np.cos(th), rr * np.sin(th)], 1)])
    tube = Manifold.extrude(cs, L, 40)
    stem = _uniform(rng, 0.08, 0.12)

    def taper(s: float) -> float:
        if s > 1 - stem:  # stem: thin
            return 0.32
        s2 = s / (1 - stem)
        return max(0.3, math.sin(math.pi * s2) ** 0.35)

    def warp(p):
        x, y, z = p
        s = z / L
        k = taper(s)
        x, y = x * k, y * k
        a = z / Rb
        # axis along an arc of radius Rb in the x-z plane; local x points to the centre
        px, pz = Rb * (1 - math.cos(a)), Rb * math.sin(a)
        nx, nz = math.cos(a), -math.sin(a)
        return (px + x * nx, y, pz + x * nz)

    solid = tube.warp(warp)
    # lie it on its side: arc in the x-y plane
    solid = solid.rotate((90, 0, 0))
    return solid, dict(length=L, radius=r0, bend_rad=bend)


def drill(rng: np.random.Generator):
    Lm = _uniform(rng, 0.14, 0.2)  # motor housing length along x
    rm = _uniform(rng, 0.024, 0.034)
    hh = _uniform(rng, 0.09, 0.13)  # handle height
    zt = hh + 0.03 + rm  # motor axis height
    motor = cylinder_x(Lm, rm, rm * 0.92).translate((-0.4 * Lm, 0, zt))
    back = Manifold.sphere(rm * 0.98, 32).scale((0.6, 1, 1)).translate((-0.4 * Lm, 0, zt))
    chuck_l = _uniform(rng, 0.025, 0.04)
    chuck = cylinder_x(chuck_l, rm * 0.6, rm * 0.4).translate((0.6 * Lm - 0.002, 0, zt))
    bit_l = _uniform(rng, 0.03, 0.07)
    bit = cylinder_x(bit_l + 0.006, 0.003, 0.0025, 16).translate((0.6 * Lm + chuck_l - 0.008, 0, zt))
    # handle: elliptical cross-section tilted back by ~15 degrees
    hw, hd = _uniform(rng, 0.026, 0.034), _uniform(rng, 0.036, 0.046)
    hcs = rounded_rect(hd, hw, 0.45 * hw, 20)
    tilt = _uniform(rng, 8, 20)
    handle = Manifold.extrude(hcs, hh + 0.03).rotate((0, tilt, 0)).translate((0.0, 0, 0.018))
    bat = chamfered_slab(_uniform(rng, 0.07, 0.09), _uniform(rng, 0.055, 0.07), 0.032, 0.008, 0.005)
    bat = bat.translate((-0.01, 0, 0.016))
    z_trig = zt - rm - 0.012
    x_trig = (z_trig - 0.018) * math.tan(math.radians(tilt)) + hd / 2 / math.cos(math.radians(tilt))
    trig = chamfered_slab(0.012, 0.012, 0.024, 0.004, 0.002).translate((x_trig + 0.002, 0, z_trig))
    parts = [motor, back, chuck, bit, handle, bat, trig]
    solid = Manifold.batch_boolean(parts, m3d.OpType.Add)
    return solid, dict(motor_length=Lm, motor_radius=rm, handle_height=hh, bit_length=bit_l)


def spray_bottle(rng: np.random.Generator):
    R = _uniform(rng, 0.028, 0.045)
    Hb = _uniform(rng, 0.11, 0.19)
    waist = _uniform(rng, 0.85, 1.0)
    zs = np.linspace(0, Hb, 14)
    rs = R * (1 - (1 - waist) * np.sin(np.pi * zs / Hb) ** 2)
    rn = 0.014
    prof = [(0.0, 0.0), (0.85 * R, 0.0)] + list(zip(rs[1:], zs[1:]))
    for t in np.linspace(0, 1, 6)[1:]:
        prof.append((rn + (rs[-1] - rn) * (1 - smoothstep(t)), Hb + 0.02 * t))
    collar_h = 0.014
    prof += [(rn + 0.002, Hb + 0.02), (rn + 0.002, Hb + 0.02 + collar_h), (0.0, Hb + 0.02 + collar_h)]
    body = revolve(prof)
    ztop = Hb + 0.02 + collar_h
    hl, hw, hhgt = _uniform(rng, 0.055, 0.08), _uniform(rng, 0.024, 0.03), _uniform(rng, 0.03, 0.04)
    head = chamfered_slab(hl, hw, hhgt, 0.01, 0.005).translate((0.2 * hl, 0, ztop + hhgt / 2 - 0.002))
    nozzle = cylinder_x(0.012, 0.006, 0.005, 20).translate((0.7 * hl - 0.002, 0, ztop + 0.6 * hhgt))
    trig = chamfered_slab(0.01, 0.014, 0.035, 0.003, 0.002).rotate((0, -15, 0))
    trig = trig.translate((0.45 * hl, 0, ztop - 0.01))
    solid = Manifold.batch_boolean([body, head, nozzle, trig], m3d.OpType.Add)
    return solid, dict(radius=R, body_height=Hb, head_length=hl)


GENERATORS = {
    "bottle": bottle,
    "bowl": bowl,
    "can": can,
    "jar": jar,
    "knife": knife,
    "cellphone": cellphone,
    "camera": camera,
    "remote_control": remote_control,
    "mug": mug,
    "box": box,
    "ball": ball,
    "banana": banana,
    "drill": drill,
    "spray_bottle": spray_bottle,
}
