"""Every decoding setting, in one place: the frozen dataclass that ``conf/infer/`` fills.

``conf/infer/default.yaml`` lists the fields with these defaults (a test keeps the two equal); detect,
train's test stage, the demo, the ablation and ``ssd6d.load_detector`` all build a ``DecoderConfig`` from
that group, and training stores the one its test stage used in the checkpoint (``extra["inference"]``) so a
loaded detector starts from the settings its model was measured with.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from ssd6d.io import CACHE_DIR


@dataclass(frozen=True)
class DecoderConfig:
    """From network outputs to detections with pose pools (``ssd6d.infer.OutputDecoder``).

    score_threshold: one value or one per class (in the checkpoint's obj_ids order). nms_iou, top_k,
    pre_nms_top_k: per-class NMS and how many boxes it sees and keeps (``decode_detections``).
    max_per_class: most detections kept per image and class (None: no cap); with a low score_threshold it
    keeps one class's clutter from filling the top_k (and the refinement's time) while the others' true
    detections fall out. top_views, top_inplanes: the pool of each detection. The paper's is 3 x 3; the
    default 12 x 3 gives the refinement and verification more to pick from (on held-out synthetic scenes,
    refined ADD(-S) recall 0.21 -> 0.38 for the demo network, 0.08 -> 0.20 for the shipped LM-O one; without
    refinement the best pose is the same). off_axis: turn each pose from its viewing ray back to the camera
    frame (networks are trained on ray-relative labels; False only for old checkpoints trained on on-axis
    labels). box_rounds: passes of a box pose head with a box correction (``ssd6d.model.box_pose``), each on
    the box the one before corrected (1: one pass, on the SSD heads' boxes); the views are the first pass's.
    box_crops: crops of each box the head's outputs are averaged over, the box itself and ones moved a little
    (``ssd6d.model.box_pose.crop_offsets``; 1: the box only). box_fit_iterations: rounds of the box ->
    translation fit (``ssd6d.infer.pool``). z_ref: metres at which the reference boxes are rendered (the paper's
    0.5 m).
    cache_dir: where reference tables are cached (None: no cache).
    """

    score_threshold: float | tuple[float, ...] = 0.5
    nms_iou: float = 0.45
    top_k: int = 100
    pre_nms_top_k: int = 1000
    max_per_class: int | None = None
    top_views: int = 12
    top_inplanes: int = 3
    off_axis: bool = True
    box_rounds: int = 1
    box_crops: int = 1
    box_fit_iterations: int = 3
    z_ref: float = 0.5
    cache_dir: str | None = CACHE_DIR

    def __post_init__(self):
        if isinstance(self.score_threshold, (list, tuple)):
            object.__setattr__(self, "score_threshold", tuple(float(s) for s in self.score_threshold))
        if not 0 < self.nms_iou <= 1 or min(self.top_k, self.pre_nms_top_k, self.top_views, self.top_inplanes) < 1:
            raise ValueError(f"need 0 < nms_iou <= 1 and top_k, pre_nms_top_k, top_views, top_inplanes >= 1, got {self}")
        if self.max_per_class is not None and self.max_per_class < 1:
            raise ValueError(f"need max_per_class >= 1 or None, got {self.max_per_class}")
        if self.z_ref <= 0 or self.box_fit_iterations < 0 or min(self.box_rounds, self.box_crops) < 1:
            raise ValueError(f"need z_ref > 0 metres, box_fit_iterations >= 0 and box_rounds, box_crops >= 1, "
                             f"got {self}")

    @classmethod
    def of(cls, value: DecoderConfig | Mapping[str, Any] | None = None, **overrides) -> DecoderConfig:
        """Itself, a ``conf/infer`` mapping, or the defaults for None; then ``overrides``. An unknown key is a
        TypeError naming it (and the known ones)."""
        values = asdict(value) if isinstance(value, DecoderConfig) else dict(value or {})
        values.update(overrides)
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise TypeError(f"unknown decoder settings {unknown}; known: {[f.name for f in fields(cls)]}")
        return cls(**values)
