"""HOI Toolkit core: hand model, objects, grasps, scenes, geometry, models, evaluation.

This package never imports ``bpy``; see docs/architecture.md for the package boundaries.
"""

__version__ = "0.1.0"
