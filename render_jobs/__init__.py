"""Headless Blender renderer of planned HOI jobs (SceneSpecs → multi-view datasets).

Needs only what Blender ships: bpy, numpy and the standard library (plus the pure-stdlib
``hoi_core.scene.spec`` and ``hoi_core.data.format``). Entry points:

- ``python -m render_jobs DIR [--shard i/n] [--device auto|cpu|gpu]`` (Python with the bpy module)
- ``blender -b -P render_jobs/run.py -- DIR [...]`` (a desktop Blender >= 4.2)

Modules: ``job`` (shards, resume, errors), ``build`` (SceneSpec → bpy scene), ``passes`` (one render
per view, EXR read-back), ``writer`` (dataset files), ``compat`` (Blender-version differences and
the OpenCV↔Blender camera), ``exr`` (numpy EXR I/O).
"""
