"""Checks of a results CSV and a detections file against the dataset, before any scoring.

A row whose image or object the dataset lacks, translations not in millimetres, a detection box outside its
image or far past it (corners [x1, y1, x2, y2] where BOP has [x, y, w, h]) stop with the file and the entry;
exact repeats are counted for a warning (BOP scores every row, so they are kept).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from ssd6d.data.bop import MM_PER_M


def check_estimates_in_dataset(estimates, frames, models, results_csv) -> None:
    """ValueError naming the first results row whose image or object the dataset does not have, or the
    file when its translations are not at the ground truth's depths (``check_depth_units``)."""
    images = {(f.scene_id, f.im_id) for f in frames}
    for line, e in enumerate(estimates, start=2):  # line 1 is the header
        if (e.scene_id, e.im_id) not in images:
            raise ValueError(f"{results_csv}: line {line}: image (scene {e.scene_id}, im {e.im_id}) is not in the dataset")
        if e.obj_id not in models:
            raise ValueError(f"{results_csv}: line {line}: object {e.obj_id} is not a model of the dataset {sorted(models)}")
    check_depth_units(estimates, frames, results_csv)


DEPTH_RANGE_FACTOR = 10.0  # how far outside the ground truth's depth range the typical estimate may lie


def check_depth_units(estimates, frames, results_csv) -> None:
    """ValueError with a unit hint when the median estimate depth is more than ``DEPTH_RANGE_FACTOR`` outside
    the ground truth's depth range: a file in metres (or in micrometres) would score 0 everywhere, silently.
    Single wild estimates are legitimate (a wrong pose) and pass."""
    gt_depths = [g.t[2] for f in frames for g in f.instances]
    if not estimates or not gt_depths:
        return
    low, high = min(gt_depths), max(gt_depths)
    depth = float(np.median([abs(e.t[2]) for e in estimates]))
    if low / DEPTH_RANGE_FACTOR <= depth <= high * DEPTH_RANGE_FACTOR:
        return
    ratio = np.sqrt(low * high) / max(depth, 1e-12)
    unit = "metres" if 300 < ratio < 3000 else "another unit"
    hint = (f"t is about {ratio:.3g}x too small (written in {unit}?)" if ratio > 1
            else f"t is about {1 / ratio:.3g}x too large")
    raise ValueError(f"{results_csv}: the median estimate depth is {depth * MM_PER_M:.4g} mm, but the ground truth "
                     f"lies at {low * MM_PER_M:.4g}-{high * MM_PER_M:.4g} mm: {hint}; BOP results hold t in millimetres")


# How far past the image's border a box may reach, as a fraction of the image's width or height: a box of the
# whole object (ssd6d's, BOP's bbox_obj) reaches past it by the part of the object the image cuts off
PAST_BORDER_TOLERANCE = 0.5


def image_size(frame) -> tuple[int, int]:
    """(width, height) of a frame's RGB image, from its header (the image is not read)."""
    with Image.open(frame.rgb_path) as im:
        return im.size


def box_outside_image(box: np.ndarray, width: int, height: int) -> str | None:
    """Why xyxy ``box`` cannot be a detection in a ``width`` x ``height`` image (None when it can): it does not
    overlap the image, or reaches past its border by more than ``PAST_BORDER_TOLERANCE`` of the image's size."""
    x1, y1, x2, y2 = box.tolist()
    if x1 >= width or y1 >= height or x2 <= 0 or y2 <= 0:
        return f"it lies outside the {width} x {height} image"
    margin_x, margin_y = PAST_BORDER_TOLERANCE * width, PAST_BORDER_TOLERANCE * height
    if x1 < -margin_x or y1 < -margin_y or x2 > width + margin_x or y2 > height + margin_y:
        return (f"it reaches from ({x1:g}, {y1:g}) to ({x2:g}, {y2:g}), more than half the {width} x {height} "
                "image past its border")
    return None


def check_detections_in_dataset(detections, frames, models, detections_json) -> None:
    """ValueError naming the first detection whose image or object the dataset does not have, or whose box
    lies outside its image or far past it (``box_outside_image``: corners given as [x1, y1, x2, y2], say)."""
    frame_of = {(f.scene_id, f.im_id): f for f in frames}
    sizes = {}
    for i, d in enumerate(detections):
        where = f"{detections_json}: detection {i}"
        if (d.scene_id, d.im_id) not in frame_of:
            raise ValueError(f"{where}: image (scene {d.scene_id}, im {d.im_id}) is not in the dataset")
        if d.obj_id not in models:
            raise ValueError(f"{where}: object {d.obj_id} is not a model of the dataset {sorted(models)}")
        if (d.scene_id, d.im_id) not in sizes:
            sizes[(d.scene_id, d.im_id)] = image_size(frame_of[(d.scene_id, d.im_id)])
        problem = box_outside_image(d.box, *sizes[(d.scene_id, d.im_id)])
        if problem is not None:
            x1, y1, x2, y2 = d.box.tolist()
            raise ValueError(f"{where}: 'bbox' [{x1:g}, {y1:g}, {x2 - x1:g}, {y2 - y1:g}] is not a box of image "
                             f"(scene {d.scene_id}, im {d.im_id}): {problem}. BOP boxes are [x, y, w, h] (top-left "
                             "corner, width, height), not corners [x1, y1, x2, y2]")


def repeated_entries(items, key) -> int:
    """How many of ``items`` repeat an earlier one exactly (equal ``key(item)``)."""
    seen = set()
    repeats = 0
    for item in items:
        k = key(item)
        repeats += k in seen
        seen.add(k)
    return repeats


def estimate_key(e) -> tuple:
    return e.scene_id, e.im_id, e.obj_id, e.score, e.R.tobytes(), e.t.tobytes()


def detection_key(d) -> tuple:
    return d.scene_id, d.im_id, d.obj_id, d.score, d.box.tobytes()


def repeat_note(path, repeats: int, total: int, what: str) -> str | None:
    """The warning (and report note) for ``repeats`` exact repeats among ``total`` entries of ``path``."""
    if not repeats:
        return None
    return (f"{path}: {repeats} of {total} {what} repeat an earlier one exactly: they are kept and scored as "
            "estimates of their own, as BOP scores every row (a repeat of a found instance's estimate is a false "
            "positive, and can take a target's place in the BOP recalls); remove them if they are not meant")
