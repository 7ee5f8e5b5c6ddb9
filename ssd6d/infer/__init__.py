"""ssd6d.infer: network outputs -> 2D detections (thresholds, per-class NMS, top-k) -> per-detection pools of
6D pose hypotheses (top views x top in-plane angles, translation from the box via cached reference tables)."""

from ssd6d.geometry.rotation import ray_rotation
from ssd6d.infer.config import DecoderConfig
from ssd6d.infer.decode import BoxDetections, class_thresholds, decode_detections
from ssd6d.infer.detections import Detections
from ssd6d.infer.detector import HypothesisDetector, OutputDecoder, object_view_mask
from ssd6d.infer.pool import HypothesisPool, hypothesis_pool
from ssd6d.infer.reference_table import ReferenceTable

__all__ = [
    "BoxDetections",
    "DecoderConfig",
    "Detections",
    "HypothesisDetector",
    "HypothesisPool",
    "OutputDecoder",
    "ReferenceTable",
    "class_thresholds",
    "decode_detections",
    "hypothesis_pool",
    "object_view_mask",
    "ray_rotation",
]
