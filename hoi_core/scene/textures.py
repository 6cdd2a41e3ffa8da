"""The SceneSpec's picture textures: which pictures a spec names (:func:`texture_refs`) and the one
exporter of scikit-image's bundled pictures (``"skimage:<name>"`` → ``<tex_dir>/<name>.png``), used
by ``hoi plan`` / ``hoi scene sample`` and by the renderer when a planned folder lacks them (field
report D7: the two copies read the spec differently and converted pictures differently).

Standard library at import time (vendored with the renderer): numpy and scikit-image are imported
only when a picture is exported, Pillow only by the default PNG writer.
"""
from __future__ import annotations

import os

from hoi_core import atomic

SKIMAGE_PREFIX = "skimage:"


def texture_refs(spec: dict) -> set[str]:
    """Every picture the spec's materials and world name (``"skimage:<name>"`` or a file)."""
    refs = set()
    mats = [spec["hand"]["material"], spec["object"]["material"]] + [d["material"] for d in spec["distractors"]]
    if spec.get("table"):
        mats.append(spec["table"]["material"])
    for m in mats:
        t = m.get("texture")
        if t and t.get("kind") == "image" and t.get("image"):
            refs.add(t["image"])
    if spec["world"].get("image"):
        refs.add(spec["world"]["image"])
    return refs


def skimage_picture(name: str):
    """scikit-image's bundled picture ``name`` as (H, W, 3) uint8 RGB: booleans → 0/255, other
    non-8-bit pictures scaled by their maximum, grey repeated, alpha dropped."""
    import numpy as np
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    elif img.dtype != np.uint8:
        img = np.clip(img.astype(np.float64) / max(float(img.max()), 1e-9) * 255, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


def _save_pil(path: str, img) -> None:
    from PIL import Image

    atomic.write_with(path, lambda tmp: Image.fromarray(img, "RGB").save(tmp, format="PNG"), fsync=False)


def export_skimage_textures(spec: dict, tex_dir: str, save_png=None) -> list[str]:
    """Write each ``skimage:<name>`` picture the spec uses that ``tex_dir`` lacks to
    ``tex_dir/<name>.png`` (sorted); returns the paths written. ``save_png(path, rgb_uint8)``
    writes one file atomically (default: Pillow). ImportError when scikit-image (or the default
    writer's Pillow) is missing and a picture has to be made."""
    save_png = save_png or _save_pil
    written = []
    for ref in sorted(r for r in texture_refs(spec) if r.startswith(SKIMAGE_PREFIX)):
        name = ref[len(SKIMAGE_PREFIX):]
        dst = os.path.join(tex_dir, f"{name}.png")
        if os.path.exists(dst):
            continue
        img = skimage_picture(name)
        os.makedirs(tex_dir, exist_ok=True)
        save_png(dst, img)
        written.append(dst)
    return written
