"""ssd6d.refine: pose refinement (RGB contour alignment, RGB-D projective ICP) and verification.

``refine_and_select`` is the entry point for a detector's hypothesis pools; ``refine_rgb``,
``refine_rgbd``, ``verify_rgb`` and ``verify_rgbd`` work on flat hypothesis batches of one image. All of them
read the objects through ``Templates`` (per-view contour and surface samples, rendered once and cached) and
take their settings from ``RefineConfig`` (``conf/refine/``).
"""

from ssd6d.refine.config import REFINE_MODES, RefineConfig, RgbdRefineConfig, RgbRefineConfig, VerifyConfig
from ssd6d.refine.contour import refine_rgb
from ssd6d.refine.hypotheses import RefineResult, RefineStatus
from ssd6d.refine.icp import refine_rgbd
from ssd6d.refine.select import Selection, refine_and_select
from ssd6d.refine.templates import TemplateConfig, Templates
from ssd6d.refine.verify import verify_rgb, verify_rgbd

__all__ = [
    "REFINE_MODES",
    "RefineConfig",
    "RefineResult",
    "RefineStatus",
    "RgbRefineConfig",
    "RgbdRefineConfig",
    "Selection",
    "TemplateConfig",
    "Templates",
    "VerifyConfig",
    "refine_and_select",
    "refine_rgb",
    "refine_rgbd",
    "verify_rgb",
    "verify_rgbd",
]
