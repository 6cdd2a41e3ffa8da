"""Estimation from images: multi-view keypoint triangulation, articulated hand fitting, visual hull.

Modules: :mod:`~hoi_core.estimate.triangulate` (numpy: confidence-weighted, outlier-robust DLT),
:mod:`~hoi_core.estimate.handfit` (torch: fit the :class:`~hoi_core.hand.HandModel` to 2D/3D
keypoints and silhouettes, and the grasp pose prior). Conventions as everywhere in the project:
metres, ``aTb`` maps frame ``b`` to frame ``a``, OpenCV cameras (x right, y down, z forward;
pixel centres at integer + 0.5).
"""
