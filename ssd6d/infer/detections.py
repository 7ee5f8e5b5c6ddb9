"""The detection result of one image: boxes, classes, scores and each box's pose hypothesis pool.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera; boxes ``xyxy`` pixels of the original
image (not the network input).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ssd6d.data.bop import Detection2D, PoseEstimate


@dataclass(frozen=True, eq=False)
class Detections:
    """N detections of one image, P pose hypotheses each.

    boxes: (N, 4) xyxy pixels; obj_ids: (N,) long dataset object ids; scores: (N,) detection scores;
    pool_R: (N, P, 3, 3); pool_t: (N, P, 3) metres; pool_scores: (N, P) p(view) * p(in-plane);
    best: (N,) long index of each detection's highest-scored hypothesis.
    """

    boxes: Tensor
    obj_ids: Tensor
    scores: Tensor
    pool_R: Tensor
    pool_t: Tensor
    pool_scores: Tensor
    best: Tensor

    def __post_init__(self):
        N, P = self.pool_scores.shape
        expected = {
            "boxes": (N, 4),
            "obj_ids": (N,),
            "scores": (N,),
            "pool_R": (N, P, 3, 3),
            "pool_t": (N, P, 3),
            "best": (N,),
        }
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"Detections.{name} must have shape {shape}, got {tuple(getattr(self, name).shape)}"
                )

    @classmethod
    def empty(cls, pool_size: int, dtype: torch.dtype = torch.float32) -> Detections:
        """No detections, with correctly shaped (0, ...) tensors for a pool of ``pool_size``."""
        zeros = torch.zeros
        return cls(
            zeros(0, 4, dtype=dtype),
            zeros(0, dtype=torch.long),
            zeros(0, dtype=dtype),
            zeros(0, pool_size, 3, 3, dtype=dtype),
            zeros(0, pool_size, 3, dtype=dtype),
            zeros(0, pool_size, dtype=dtype),
            zeros(0, dtype=torch.long),
        )

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def best_R(self) -> Tensor:
        """(N, 3, 3) rotation of each detection's best hypothesis."""
        return self.pool_R[torch.arange(len(self)), self.best]

    @property
    def best_t(self) -> Tensor:
        """(N, 3) translation (metres) of each detection's best hypothesis."""
        return self.pool_t[torch.arange(len(self)), self.best]

    def to_pose_estimates(self, scene_id: int, im_id: int, time: float = -1.0) -> list[PoseEstimate]:
        """One BOP pose estimate per detection: its best pose, scored by the detection score."""
        R, t = self.best_R.double().cpu().numpy(), self.best_t.double().cpu().numpy()
        return [
            PoseEstimate(scene_id, im_id, int(obj_id), float(score), R[i], t[i], time)
            for i, (obj_id, score) in enumerate(zip(self.obj_ids.tolist(), self.scores.tolist()))
        ]

    def to_detections_2d(self, scene_id: int, im_id: int, time: float = -1.0) -> list[Detection2D]:
        """One BOP 2D detection per detection: its network box (xyxy, not the box of its rendered pose), in
        the same order and with the same score as ``to_pose_estimates``."""
        boxes = self.boxes.double().cpu().numpy()
        return [
            Detection2D(scene_id, im_id, int(obj_id), float(score), boxes[i], time)
            for i, (obj_id, score) in enumerate(zip(self.obj_ids.tolist(), self.scores.tolist()))
        ]


def select(detections: Detections, keep: Tensor) -> Detections:
    """The detections ``keep`` (a bool mask or indices) of ``detections``."""
    return Detections(*(getattr(detections, f.name)[keep] for f in fields(Detections)))


def concatenate(parts: list[Detections]) -> Detections:
    """The detections of ``parts``, one after another."""
    return Detections(*(torch.cat([getattr(p, f.name) for p in parts]) for f in fields(Detections)))
