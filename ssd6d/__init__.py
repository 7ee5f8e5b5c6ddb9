"""ssd6d: SSD-6D single-shot 6D pose estimation, trained on synthetic renders.

Conventions used everywhere in the package (see README and docs/design.md):

- Units are metres. BOP files (mm) are converted at the reading/writing boundary only.
- Poses are column-vector ``x_cam = R @ x_model + t`` (BOP's ``cam_R_m2c``, ``cam_t_m2c``),
  OpenCV camera: x right, y down, z forward. pyrender's OpenGL camera is converted in ``render/`` only.
- Boxes are ``xyxy`` pixels; BOP's ``xywh`` at the boundary only.
- Images are ``(B, 3, H, W)`` float RGB in [0, 1]; intrinsics ``K`` are ``(B, 3, 3)``.
"""

import ssd6d.environment  # noqa: F401  (first: the OpenGL/threads environment, before anything loads GL)

__version__ = "0.1.0"
__all__ = ["Pose", "PoseDetector", "evaluate_results", "load_detector"]


def __getattr__(name: str):
    """The API (``ssd6d.api``) on first use: ``import ssd6d`` alone loads no torch."""
    if name in __all__:
        from ssd6d import api

        return getattr(api, name)
    raise AttributeError(f"module 'ssd6d' has no attribute {name!r}")
