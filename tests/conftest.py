"""Shared test set-up.

- bpy writes to ~/.config/blender and ~/.cache: point it at a temporary folder before anything
  imports bpy, so tests touch nothing outside the repository or the temp folder.
- With CI=true a skipped test is a failure: a missing dependency must never hide in CI.
- ``umask_022``: a test run under umask 022 (tests/cli/test_output_modes.py, tests/test_atomic.py).
"""
from __future__ import annotations

import os
import tempfile

import pytest

_TMP = tempfile.mkdtemp(prefix="hoi-tests-")
os.environ.setdefault("BLENDER_USER_RESOURCES", os.path.join(_TMP, "blender_user"))
os.environ.setdefault("XDG_CACHE_HOME", os.path.join(_TMP, "cache"))

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if IN_CI and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = f"skipped under CI=true (skips are failures in CI): {report.longrepr}"


@pytest.fixture()
def umask_022():
    """Run the test under umask 022 (outputs must get 0644 files and 0755 folders)."""
    old = os.umask(0o022)
    yield
    os.umask(old)
