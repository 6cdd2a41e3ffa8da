"""Moved: this evaluation code lives in :mod:`hoi_core.eval.ihoi` (evaluation belongs to ``hoi_core.eval``).

This old path is the same module object (every name, private ones included), for old imports.
"""
import sys

from hoi_core.eval import ihoi as _moved

sys.modules[__name__] = _moved
