"""The add-on's operators: import, hands, background jobs."""
from . import hand, import_result, jobs

_MODULES = (import_result, hand, jobs)


def register():
    for m in _MODULES:
        m.register()


def unregister():
    for m in reversed(_MODULES):
        m.unregister()
