"""Reading and writing datasets in the BOP format, one module per kind of file:

- ``format``: what every BOP file shares (``BopFormatError``, millimetres, JSON fields, boxes)
- ``models``: object meshes, ``models_info.json`` (``ObjectModel``) and the objects' names (``names.json``)
- ``scenes``: frames and their ground truth (``Frame``, ``GtInstance``), the evaluation targets
- ``writer``: writing scenes (``SceneWriter``)
- ``results``: pose estimates in BOP's results CSV (``PoseEstimate``)
- ``detections``: 2D detections in BOP's detection results JSON (``Detection2D``)

Format: https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md

Conventions (the whole package uses them; this package is the only place that sees BOP's units):
- Units: BOP files are in millimetres (meshes, ``cam_t_m2c``, ``models_info.json``, results ``t``,
  depth PNG * ``depth_scale``); everything returned here is in metres, and converted back when written.
- Pose: ``x_cam = R @ x_model + t`` (BOP ``cam_R_m2c``, ``cam_t_m2c``), OpenCV camera
  (x right, y down, z forward).
- Boxes: ``xyxy`` pixel edges in the code (``x2`` = last column + 1, as ``ssd6d.data.synthetic_scenes`` and
  ``ssd6d.data.compose`` measure masks), BOP ``xywh`` in the files, where ``w`` = last column - first (the
  BOP toolkit's ``calc_2d_bbox``): read as ``(x, y, x + w + 1, y + h + 1)``, written as
  ``(x1, y1, x2 - x1 - 1, y2 - y1 - 1)``. BOP's marker for "no visible pixel", ``[-1, -1, -1, -1]``, is
  kept as ``[-1, -1, -1, -1]`` in both forms. BOP's 2D detection results (``write_detections_json``) use
  COCO's ``xywh`` instead, ``w = x2 - x1``.
- Images: ``Frame.read_rgb`` gives a torch ``(3, H, W)`` float RGB tensor in [0, 1].

A malformed or missing file raises :class:`BopFormatError` naming the file, the key and what was
expected. Every file written goes to a temporary name first and is renamed when complete.
"""

from ssd6d.data.bop.detections import Detection2D, read_detections_json, write_detections_json
from ssd6d.data.bop.format import MM_PER_M, BopFormatError
from ssd6d.data.bop.models import (
    ObjectModel,
    load_models,
    load_models_info,
    object_model_from_mesh,
    read_object_names,
    write_models,
)
from ssd6d.data.bop.results import ROTATION_TOLERANCE, PoseEstimate, read_results_csv, write_results_csv
from ssd6d.data.bop.scenes import Frame, GtInstance, load_frames, load_scene, load_targets
from ssd6d.data.bop.writer import SceneWriter, write_scene

__all__ = [
    "MM_PER_M", "ROTATION_TOLERANCE", "BopFormatError", "Detection2D", "Frame", "GtInstance", "ObjectModel",
    "PoseEstimate", "SceneWriter", "load_frames", "load_models", "load_models_info", "load_scene", "load_targets",
    "object_model_from_mesh", "read_detections_json", "read_object_names", "read_results_csv", "write_detections_json",
    "write_models", "write_results_csv", "write_scene",
]
