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


_TRAIN_CHILD = r"""
import importlib.util, json, sys
from pathlib import Path

import torch

torch.set_num_threads(1)
fixtures_py, root = sys.argv[1], Path(sys.argv[2])
spec = importlib.util.spec_from_file_location("hoi_train_fixtures", fixtures_py)
fx = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fx)
from hoi_core.cli.main import main
from hoi_core.train.ae import train_ae
from hoi_core.train.svho import train_svho

ds = fx.make_dataset(root / "dataset")
ck = {}
for part in ("hand", "object"):
    r = train_ae(ds, part, root / f"ae_{part}", preset="tiny", steps=80, batch=3, lr=3e-3, seed=1, split="all",
                 ckpt_every=40, log_every=40, device="cpu", quiet=True)
    ck[part] = r["checkpoint"]
r = train_svho(ds, ck["hand"], ck["object"], root / "svho", preset="tiny", steps=100, batch=4, lr=3e-3, seed=2,
               split="all", ckpt_every=15, log_every=15, device="cpu", quiet=True)
rc = main(["reconstruct", str(ds / "frames" / "000000"), "--views", "0,1", "--wrist", "gt", "--checkpoint", r["checkpoint"],
           "--out", str(root / "reference")])
print(json.dumps({"dataset": str(ds), "checkpoint": r["checkpoint"], "reference": str(root / "reference"), "rc": rc}))
"""


@pytest.fixture(scope="session")
def svho_model(tmp_path_factory):
    """A tiny SVHO checkpoint trained through the real trainers on tests/train's analytic dataset
    (its ``make_dataset``: a sphere "hand" and a box "object" per frame, 4 views at 96²), plus a
    reference ``hoi reconstruct`` of frame 000000 from views 0,1. Trained in a child process so
    torch never loads beside bpy (as in Blender, where jobs run in a child process)."""
    import json
    import os
    import subprocess

    root = tmp_path_factory.mktemp("svho")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", _TRAIN_CHILD, str(ROOT / "tests" / "train" / "conftest.py"), str(root)],
                       capture_output=True, text=True, timeout=600, env=env, cwd=str(ROOT))
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["rc"] == 0, p.stderr[-3000:]
    spec = importlib.util.spec_from_file_location("hoi_train_fixtures", ROOT / "tests" / "train" / "conftest.py")
    fx = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fx)
    return {"dataset": Path(out["dataset"]), "checkpoint": Path(out["checkpoint"]),
            "reference": Path(out["reference"]), "fixtures": fx}
