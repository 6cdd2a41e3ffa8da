"""Seeded scene sampling: camera rigs, lights, materials, backgrounds, table, clutter, and the
composition of one hand-object frame into a :mod:`SceneSpec <hoi_core.scene.spec>`.

Every sampler takes a ``numpy.random.Generator``; :func:`compose_scene` takes an int seed and
splits it into independent streams (object, grasp, placement, rig, lights, materials, clutter), so
changing e.g. the clutter count never moves the cameras of the same seed.

World frame ``w``: metres, +z up; the table top is the plane z = 0 (frame ``t`` = ``w`` up to a yaw)
centred on the origin. Cameras follow the OpenCV convention (``cTw``). See docs/scene-spec.md.

The samplers live in :mod:`~hoi_core.scene.rig` (camera rigs), :mod:`~hoi_core.scene.appearance`
(materials, lights, world), :mod:`~hoi_core.scene.clutter` (distractors),
:mod:`~hoi_core.scene.grasps` (the frame's grasp and hand) and :mod:`~hoi_core.scene.compose` (the
frame); this module re-exports them under their old names.
"""
from __future__ import annotations

from hoi_core.scene.appearance import (OBJECT_IMAGES, SKIN_TONES_SRGB, TABLE_IMAGES, WORLD_IMAGES,  # noqa: F401
                                       _c3, _random_color, cylindrical_uv, linear_to_srgb, object_material,
                                       sample_lights, sample_world, skin_material, srgb_to_linear, table_material)
from hoi_core.scene.clutter import MAX_CLUTTER, place_distractors, xy_disc  # noqa: F401
from hoi_core.scene.compose import (_MESH_CACHE, SceneError, SceneSettings, _grasp_params,  # noqa: F401
                                    _load_source, _split_rngs, _write_mesh, compose_scene, pool_object)
from hoi_core.scene.grasps import (_HAND_CACHE, RELAXED_GRASP_GATE, _grasp, _grasp_quality,  # noqa: F401
                                   _hand_model, _library_grasp, default_library, grasp_acceptable,
                                   params_to_world, pose_hand)
from hoi_core.scene.rig import (RIGS, _apply, _inv, _matrix_to_rotvec, _rigid, _rot_z,  # noqa: F401
                                _rotvec_to_matrix, light_wTl, look_at_cTw, sample_rig)
