"""COCO-style 2D detection AP (AP@[.5:.95], AP50, AP75) by pycocotools, as BOP's 2D detection task computes it
(the BOP toolkit's scripts/eval_bop22_coco.py with ann_type "bbox").

Ground truth (``coco_ground_truth``) as the toolkit's ``scene_gt_coco.json`` (scripts/calc_gt_coco.py), from
``scene_gt_info.json``:

- boxes ``"amodal"``, the toolkit's default and BOP'22's 2D detection task: the box of the whole object's
  silhouette inside the image (the toolkit takes it from the mask/ image; here ``bbox_obj`` clipped to the
  image, the same box but where the silhouette's part inside is narrower than the clipped box). It is also
  the box ssd6d predicts and turns into a translation. ``"modal"``: ``bbox_visib``, the
  box of the visible part (the toolkit's ``scene_gt_coco_modal.json``).
- every instance with a visible pixel (``bbox_visib`` is not [-1, -1, -1, -1]). The toolkit marks those under
  10 % visible ``ignore``, but pycocotools' COCOeval overwrites that flag with ``iscrowd`` (cocoeval.py,
  ``_prepare``), so they count in BOP's numbers, and count here.
- the frames given (``evaluate``: the images of the targets, test_targets_bop19.json where the dataset has it,
  as the toolkit keeps only the targets' images); each (scene_id, im_id) is one COCO image id.

Detections (``coco_results``): BOP's 2D detection results as they are, COCO ``xywh`` boxes not clipped to the
image, of the ground truth's images only. AP is COCO's: greedy matching by score at IoU >= 0.5, 0.55, ..., 0.95,
precision interpolated at 101 recall points, the mean over the objects that have ground truth, at most 100
detections per image and object. The paper's AP (``ssd6d.eval.detection``) differs: IoU > 0.5, the exact area
under the curve, per object, against rendered boxes and with detection boxes clipped to the image.
Annotation ``area`` is the box's (COCO's size ranges only use it; they are not reported).
"""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np

from ssd6d.data.bop.format import NO_BOX
from ssd6d.eval.report_checks import image_size

COCO_METRICS = ("AP", "AP50", "AP75")  # COCOeval.stats[:3]: AP@[.5:.95], AP at IoU 0.5, at IoU 0.75
BOX_TYPES = ("amodal", "modal")


def _xywh(box) -> list[float]:
    x1, y1, x2, y2 = (float(v) for v in box)
    return [x1, y1, x2 - x1, y2 - y1]


def coco_ground_truth(frames, obj_ids, boxes: str = "amodal") -> dict | None:
    """The COCO ground truth (``images``, ``annotations``, ``categories``) of ``frames`` (``ssd6d.data.bop.Frame``)
    for the objects ``obj_ids`` (module docstring); None when a frame has no scene_gt_info.json boxes."""
    if boxes not in BOX_TYPES:
        raise ValueError(f"COCO boxes must be one of {BOX_TYPES}, got {boxes!r}")
    images, annotations = [], []
    for image_id, frame in enumerate(frames):
        width, height = image_size(frame)
        images.append({"id": image_id, "scene_id": frame.scene_id, "im_id": frame.im_id, "width": width,
                       "height": height})
        for g in (g for g in frame.instances if g.obj_id in obj_ids):
            if g.bbox_obj is None:
                return None
            if tuple(g.bbox_visib) == NO_BOX:  # no visible pixel: not in the toolkit's file
                continue
            box = np.clip(g.bbox_obj, 0, [width, height, width, height]) if boxes == "amodal" else g.bbox_visib
            x, y, w, h = _xywh(box)
            # ids from 1: COCOeval takes a matched id of 0 for "unmatched"
            annotations.append({"id": len(annotations) + 1, "image_id": image_id, "category_id": g.obj_id,
                                "bbox": [x, y, w, h], "area": w * h, "iscrowd": 0})
    categories = [{"id": int(o), "name": str(o)} for o in sorted(obj_ids)]
    return {"images": images, "annotations": annotations, "categories": categories}


def coco_results(detections, ground_truth: dict) -> list[dict]:
    """COCO detection results of ``detections`` (``ssd6d.data.bop.Detection2D``) in the images of
    ``ground_truth``; the others are left out."""
    image_ids = {(im["scene_id"], im["im_id"]): im["id"] for im in ground_truth["images"]}
    return [{"image_id": image_ids[(d.scene_id, d.im_id)], "category_id": int(d.obj_id), "score": float(d.score),
             "bbox": _xywh(d.box)} for d in detections if (d.scene_id, d.im_id) in image_ids]


def coco_detection_ap(ground_truth: dict, results: list[dict]) -> dict[str, float | None]:
    """``{"AP", "AP50", "AP75"}`` of ``results`` on ``ground_truth`` by pycocotools' COCOeval (iouType "bbox",
    its default parameters); None where no ground truth box counts. No detections give 0."""
    from pycocotools.cocoeval import COCOeval  # imported here: only evaluate needs it

    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints every step
        gt = _coco(ground_truth)
        # loadRes adds ids and areas to the dicts it is given, and cannot take an empty list
        dt = gt.loadRes(copy.deepcopy(results)) if results else _coco({**ground_truth, "annotations": []})
        evaluation = COCOeval(gt, dt, "bbox")
        evaluation.evaluate()
        evaluation.accumulate()
        evaluation.summarize()
    return {name: None if value < 0 else float(value) for name, value in zip(COCO_METRICS, evaluation.stats)}


def _coco(dataset: dict):
    from pycocotools.coco import COCO

    coco = COCO()
    coco.dataset = copy.deepcopy(dataset)
    coco.createIndex()
    return coco
