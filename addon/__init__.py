"""HOI Toolkit Blender extension: import hand-object results, add and pose hands, render datasets
and reconstruct from the UI (docs/addon.md).

This file only registers and unregisters; the work lives in the sub-modules. Built into an
installable extension zip by ``make extension`` (tools/build_extension.py), which vendors the light
parts of ``hoi_core`` into ``_vendor/``.
"""
from . import operators, prefs, props, ui

_MODULES = (prefs, props, operators, ui)


def register():
    for m in _MODULES:
        m.register()


def unregister():
    for m in reversed(_MODULES):
        m.unregister()
