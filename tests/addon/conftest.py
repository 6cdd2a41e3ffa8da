"""Fixtures for the add-on tests: the staged extension (built by tools/build_extension.py, so the
tests exercise the vendored layout that ships), a registered add-on on an empty scene, and result
folders written with ``hoi_core.result``."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _build_tool():
    spec = importlib.util.spec_from_file_location("hoi_build_extension", ROOT / "tools" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def build_tool():
    return _build_tool()


@pytest.fixture(scope="session")
def staged(tmp_path_factory, build_tool):
    out = tmp_path_factory.mktemp("ext")
    src, _ = build_tool.stage(out)
    return src


@pytest.fixture(scope="session")
def addon(staged):
    """The staged extension package ``hoi_toolkit``, imported from its staging folder."""
    import bpy  # noqa: F401  (bpy first: the add-on needs it)

    sys.path.insert(0, str(staged.parent))
    import hoi_toolkit

    assert hoi_toolkit.core.VENDORED
    return hoi_toolkit


@pytest.fixture
def registered(addon):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    yield addon
    addon.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)


from addon_fixtures import make_result  # noqa: E402


@pytest.fixture
def result_dir(tmp_path):
    return make_result(tmp_path)
