"""Seeded appearance of a scene: materials (skin, objects, table), lights, the world background
and the cylindrical UV mapping used for image textures. Colours are linear RGB."""
from __future__ import annotations

import math

import numpy as np

from hoi_core.scene.rig import light_wTl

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
