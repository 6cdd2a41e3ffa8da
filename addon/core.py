"""The light parts of ``hoi_core`` that the add-on uses (numpy + standard library only).

In the built extension they are vendored under ``<package>/_vendor/hoi_core`` with their imports
rewritten to relative ones (tools/build_extension.py), so the extension is self-contained. In a
development checkout (the ``addon`` folder loaded directly) there is no ``_vendor`` and the
repository's ``hoi_core`` is used instead.
"""
from __future__ import annotations

import importlib
import os

VENDOR_DIR = os.path.join(os.path.dirname(__file__), "_vendor")
VENDORED = os.path.isdir(os.path.join(VENDOR_DIR, "hoi_core"))


def _load(name: str):
    if VENDORED:
        return importlib.import_module(f"{__package__}._vendor.hoi_core.{name}")
    return importlib.import_module(f"hoi_core.{name}")


def result():
    """``hoi_core.result``: the Result format (read/write/validate, from_frame)."""
    return _load("result")


def progress():
    """``hoi_core.progress``: the machine-readable progress lines of the toolkit's commands."""
    return _load("progress")


def spec():
    """``hoi_core.scene.spec``: the SceneSpec (used for dataset job settings)."""
    return _load("scene.spec")


def compat():
    """``render_jobs.compat`` (numpy; bpy only inside its functions): the one OpenCV -> Blender
    camera conversion, ``opencv_to_blender_camera``. Vendored beside ``hoi_core`` in the extension."""
    if VENDORED:
        return importlib.import_module(f"{__package__}._vendor.render_jobs.compat")
    return importlib.import_module("render_jobs.compat")


def numpy_hand():
    """``hoi_core.hand.numpy_hand`` (torch-free hand model), or None when it is not available."""
    try:
        return _load("hand.numpy_hand")
    except ImportError:
        return None


def poses():
    """``hoi_core.hand.poses`` (``PRESETS``), or None when it is not available."""
    try:
        return _load("hand.poses")
    except ImportError:
        return None


def toolkit_root() -> str | None:
    """A folder to put on a child process's PYTHONPATH so that ``hoi_core`` and ``render_jobs``
    import there: the vendored copy in the extension, else the repository of a development
    checkout (None when neither holds them)."""
    if VENDORED:
        return VENDOR_DIR
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return repo if os.path.isdir(os.path.join(repo, "hoi_core")) else None
