"""The 6-DoF pose update of the RGB and RGB-D refiners (``ssd6d.refine.robust_lm``, ``ssd6d.refine.icp``).

``delta = (omega, v)`` (N, 6) gives ``R' = exp(omega) R`` and ``t' = t + v``: a rotation about the object's
origin (expressed in camera axes) followed by a translation, which keeps rotation and translation nearly
decoupled in the normal equations (a rotation about the camera centre would move the object sideways by
``|omega| * depth``). Poses float64: ``R: (N, 3, 3)``, ``t: (N, 3)`` metres, ``x_cam = R @ x_model + t``.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import vector_to_skew_symmetric_matrix
from torch import Tensor


def apply_pose_update(R: Tensor, t: Tensor, delta: Tensor) -> tuple[Tensor, Tensor]:
    """``R' = exp(omega) R``, ``t' = t + v`` for delta = (omega, v) (N, 6); see the module docstring.

    The so(3) exponential is ``torch.linalg.matrix_exp`` of the skew matrix: exact, smooth at 0 (autograd
    differentiates it there) and cheaper under forward-mode AD than a branched Rodrigues formula.
    """
    return torch.linalg.matrix_exp(vector_to_skew_symmetric_matrix(delta[:, :3])) @ R, t + delta[:, 3:]
