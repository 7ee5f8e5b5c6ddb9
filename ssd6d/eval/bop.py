"""BOP'19 pose evaluation protocol: greedy matching per target and the average recalls of VSD, MSSD, MSPD (the
errors themselves: ``ssd6d.eval.bop_errors``).

Definitions follow the BOP toolkit (eval_calc_scores.py, eval_bop19_pose.py); the numbers below are the toolkit's:
- Correct when error < threshold: VSD 0.05..0.5; MSSD 0.05..0.5 x diameter; MSPD 5..50 px x (width / 640).
- Per target (scene, image, object) only the ``inst_count`` best-scored estimates are kept (n_top = -1).
  Estimates are matched greedily in descending score to the still-free *valid* GT instance of the same object
  with the lowest error below the threshold (separately for each threshold). Invalid GT can be matched by
  nobody and is not counted. Extra and duplicate estimates are not penalised (recall only).
- Valid GT ("targets" of the recall), for a target (scene, image, object) with ``inst_count`` n. GT of an
  object without a target in its image is never valid. Two rules (``visib_gt_min``):

  * toolkit rule, ``visib_gt_min < 0`` (the default, as the current toolkit's eval_bop19_pose.py and
    eval_calc_scores.py, ``visib_gt_min = -1``): the GT instances of that object in that image are ranked by
    visib_fract, descending (a stable sort: ties keep the scene_gt.json order), and the first n are valid,
    the others not, *whatever their visib_fract*: an instance below 0.1 is valid when it is among the first
    n, a well visible one beyond the first n is not. With fewer than n instances all are valid (the recall
    counts the instances, not n).
  * visib_fract rule, ``visib_gt_min >= 0`` (0.1: the toolkit's earlier default, ``VISIB_GT_MIN``): every GT
    instance of the object with visib_fract >= visib_gt_min is valid; inst_count then only bounds how many
    estimates are kept.

  BOP's own targets files count the instances with visib_fract >= 0.1 (the toolkit's ``get_im_targets``), so
  on them the two rules agree; they differ for a targets file that lists fewer (or more) instances than
  are 10 % visible, or visib_fract values computed anew.
- Recall = matched valid GT / valid GT; AR_X = mean recall over X's thresholds (x taus for VSD);
  AR = mean(AR_VSD, AR_MSSD, AR_MSPD).

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera; estimates before ground truth in signatures;
depth maps (H, W) in metres with 0 = no measurement. Known deviations from the toolkit: no bounding-sphere
shortcuts (errors are computed exactly; this changes no correctness decision at BOP's thresholds), and
Kornia's projection ignores the skew entry K[0, 1] (zero for all BOP datasets).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ssd6d.eval.bop_errors import (
    MAX_SYM_DISC_STEP,
    VSD_DELTA,
    VSD_TAUS,
    mspd,
    mssd,
    record_field,
    symmetry_transformations,
    vsd,
)
from ssd6d.eval.pose import as_float64, model_points

# Same float values as the toolkit's np.arange calls (matters only for errors exactly on a threshold).
VSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)
MSSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)  # x diameter
MSPD_THRESHOLDS = np.arange(5, 51, 5).astype(np.float64)  # px at an image width of 640
VISIB_GT_MIN = 0.1  # the visib_fract rule's threshold (also how BOP's targets files were made)
TOOLKIT_RULE = -1.0  # visib_gt_min of the toolkit rule: the inst_count most visible instances are valid


# ----------------------------------------------------------------------------------------------------------
# Matching and recall
# ----------------------------------------------------------------------------------------------------------
def match_greedy(scores, errors, gt_valid, thresholds) -> np.ndarray:
    """BOP greedy matching of one (image, object) for several thresholds at once.

    scores: (E,); errors: (E, G) error of each estimate w.r.t. each GT instance of the object;
    gt_valid: (G,) bool; thresholds: (K,). Estimates in descending score (stable) each take the free valid
    GT with the lowest error < threshold. Returns (K, E) matched GT index, -1 for none.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    gt_valid = np.asarray(gt_valid, dtype=bool).reshape(-1)
    errors = np.asarray(errors, dtype=np.float64)
    if errors.size != len(scores) * len(gt_valid):
        raise ValueError(f"errors {errors.shape}: expected ({len(scores)} estimates, {len(gt_valid)} GT)")
    errors = errors.reshape(len(scores), len(gt_valid))
    thresholds = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    matched = np.full((len(thresholds), len(scores)), -1, dtype=np.int64)
    taken = np.zeros((len(thresholds), len(gt_valid)), dtype=bool)
    rows = np.arange(len(thresholds))
    for e in np.argsort(-scores, kind="stable"):  # sequential by definition: each match removes a GT
        free = ~taken & gt_valid[None, :] & (errors[e][None, :] < thresholds[:, None])
        best = np.where(free, errors[e][None, :], np.inf).argmin(axis=1)
        hit = free.any(axis=1)
        matched[hit, e] = best[hit]
        taken[rows[hit], best[hit]] = True
    return matched


@dataclass
class TargetErrors:
    """Errors of the kept estimates of one target (scene_id, im_id, obj_id) against the object's GT instances.

    scores: (E,); gt_valid: (G,); errors: name -> (E, G) or, for VSD, (E, G, T) (one slice per tau).
    Errors are already normalised: MSSD / diameter, MSPD x 640 / width (px), VSD unitless.
    """

    scene_id: int
    im_id: int
    obj_id: int
    scores: np.ndarray
    gt_valid: np.ndarray
    errors: dict[str, np.ndarray] = field(default_factory=dict)


def recall_per_threshold(targets: Sequence[TargetErrors], name: str, thresholds) -> tuple[np.ndarray, dict]:
    """Recall at each threshold over all targets, and per object.

    For VSD errors (E, G, T) the recalls are (T, K) (tau x threshold). Returns (recall, {obj_id: recall}).
    Raises ValueError when there is no valid GT at all (recall undefined).
    """
    thresholds = np.asarray(thresholds, dtype=np.float64)
    valid_per_obj: dict[int, int] = defaultdict(int)
    tp_per_obj: dict[int, np.ndarray] = {}
    for target in targets:
        err = target.errors[name]
        err = err[..., None] if err.ndim == 2 else err  # (E, G, T)
        tp = np.array([
            (match_greedy(target.scores, err[..., k], target.gt_valid, thresholds) >= 0).sum(axis=1)
            for k in range(err.shape[2])
        ])  # (T, K): every match is a valid GT, so counting matched estimates counts matched GT
        valid_per_obj[target.obj_id] += int(np.sum(target.gt_valid))
        tp_per_obj[target.obj_id] = tp_per_obj.get(target.obj_id, 0) + tp
    total_valid = sum(valid_per_obj.values())
    if total_valid == 0:
        raise ValueError("no valid ground-truth instance among the targets: recall is undefined")
    squeeze = lambda x: x[0] if x.shape[0] == 1 else x
    total = squeeze(sum(tp_per_obj.values()) / total_valid)
    per_obj = {o: squeeze(tp_per_obj[o] / n) for o, n in valid_per_obj.items() if n > 0}
    return total, per_obj


# ----------------------------------------------------------------------------------------------------------
# Gluing: estimates + frames + models + targets -> BOP scores
# ----------------------------------------------------------------------------------------------------------
def _image_width(frame) -> int:
    from PIL import Image

    with Image.open(record_field(frame, "rgb_path")) as image:  # reads the header only
        return image.size[0]


def _kept_estimates(estimates, targets, n_top: int) -> dict[tuple[int, int, int], list]:
    """Per target key, its estimates sorted by descending score (stable), cut to n_top (-1: inst_count)."""
    by_key: dict[tuple[int, int, int], list] = defaultdict(list)
    for est in estimates:
        by_key[(int(record_field(est, "scene_id")), int(record_field(est, "im_id")), int(record_field(est, "obj_id")))].append(est)
    kept = {}
    for target in targets:
        key = (int(record_field(target, "scene_id")), int(record_field(target, "im_id")), int(record_field(target, "obj_id")))
        count = int(record_field(target, "inst_count")) if n_top == -1 else (None if n_top == 0 else n_top)
        ests = sorted(by_key.get(key, []), key=lambda e: float(record_field(e, "score")), reverse=True)
        kept[key] = ests[:count]
    return kept


def valid_gt_mask(instances, inst_count: int, visib_gt_min: float, where: tuple) -> np.ndarray:
    visib = [record_field(g, "visib_fract") for g in instances]
    if any(v is None for v in visib):
        raise ValueError(f"(scene, im, obj) = {where}: GT without visib_fract (scene_gt_info.json missing?)")
    visib = np.asarray(visib, dtype=np.float64)
    if visib_gt_min >= 0:
        return visib >= visib_gt_min
    valid = np.zeros(len(visib), dtype=bool)
    valid[np.argsort(-visib, kind="stable")[:inst_count]] = True
    return valid


def _stack_poses(items) -> tuple[torch.Tensor, torch.Tensor]:
    R = torch.stack([as_float64(record_field(x, "R"), "R").reshape(3, 3) for x in items])
    t = torch.stack([as_float64(record_field(x, "t"), "t").reshape(3) for x in items])
    return R, t


@dataclass
class _Pairs:
    """All (estimate, GT) pairs of one target: estimate i with GT j at row i * G + j."""

    record: int  # index into the TargetErrors list
    frame_key: tuple[int, int]
    obj_id: int
    R_est: torch.Tensor  # (E, 3, 3)
    t_est: torch.Tensor  # (E, 3)
    R_gt: torch.Tensor  # (G, 3, 3)
    t_gt: torch.Tensor  # (G, 3)

    def rows(self) -> tuple[torch.Tensor, ...]:
        E, G = len(self.R_est), len(self.R_gt)
        return (self.R_est.repeat_interleave(G, 0), self.t_est.repeat_interleave(G, 0),
                self.R_gt.repeat(E, 1, 1), self.t_gt.repeat(E, 1))


def _pair_estimates_with_gt(kept, targets, frame_of, visib_gt_min) -> tuple[list[TargetErrors], list[_Pairs]]:
    """One TargetErrors per target (errors still empty) and the pose pairs whose errors are to be computed."""
    results, pairs = [], []
    for target in targets:
        key = (int(record_field(target, "scene_id")), int(record_field(target, "im_id")), int(record_field(target, "obj_id")))
        instances = [g for g in record_field(frame_of[key[:2]], "instances") if int(record_field(g, "obj_id")) == key[2]]
        ests = kept[key]
        gt_valid = valid_gt_mask(instances, int(record_field(target, "inst_count")), visib_gt_min, key)
        scores = np.array([float(record_field(e, "score")) for e in ests])
        E, G = len(ests), len(instances)
        # Without estimates or GT nothing can match: placeholders keep the shapes consistent.
        results.append(TargetErrors(*key, scores=scores, gt_valid=gt_valid, errors={
            "mssd": np.full((E, G), np.inf), "mspd": np.full((E, G), np.inf), "vsd": np.ones((E, G, len(VSD_TAUS)))}))
        if E and G:
            pairs.append(_Pairs(len(results) - 1, key[:2], key[2], *_stack_poses(ests), *_stack_poses(instances)))
    return results, pairs


def _fill_point_errors(results, pairs, models, points, symmetries, frame_of, widths) -> None:
    """MSSD / diameter and MSPD x 640 / width of every pair, one batched call per object."""
    by_obj: dict[int, list[_Pairs]] = defaultdict(list)
    for pair in pairs:
        by_obj[pair.obj_id].append(pair)
    for obj_id, group in by_obj.items():
        rows = [pair.rows() for pair in group]
        R_e, t_e, R_g, t_g = (torch.cat(x) for x in zip(*rows))
        counts = [len(r[0]) for r in rows]
        K = torch.cat([as_float64(record_field(frame_of[p.frame_key], "K"), "K").reshape(1, 3, 3).expand(n, 3, 3)
                       for p, n in zip(group, counts)])
        scale = torch.cat([torch.full((n,), 640.0 / widths[p.frame_key], dtype=torch.float64)
                           for p, n in zip(group, counts)])
        e_mssd = mssd(R_e, t_e, R_g, t_g, points[obj_id], symmetries[obj_id]) / float(record_field(models[obj_id], "diameter"))
        e_mspd = mspd(R_e, t_e, R_g, t_g, K, points[obj_id], symmetries[obj_id]) * scale
        for pair, part_mssd, part_mspd in zip(group, e_mssd.split(counts), e_mspd.split(counts)):
            shape = (len(pair.R_est), len(pair.R_gt))
            results[pair.record].errors["mssd"] = part_mssd.reshape(shape).numpy()
            results[pair.record].errors["mspd"] = part_mspd.reshape(shape).numpy()


def _render_depth(renderer, obj_id: int, R: torch.Tensor, t: torch.Tensor, K) -> torch.Tensor:
    return as_float64(renderer.render([obj_id], R[None], t[None], K, rgb=False).depth, "rendered depth")


def _fill_vsd(results, pairs, models, frame_of, renderer, read_depth, delta) -> None:
    """VSD of every pair; each pose is rendered alone (the renderer's depth is that of all rendered objects)."""
    scene_depth: dict[tuple[int, int], torch.Tensor] = {}
    for pair in pairs:
        frame = frame_of[pair.frame_key]
        K = record_field(frame, "K")
        if pair.frame_key not in scene_depth:  # targets come image by image: keep one depth map
            scene_depth = {pair.frame_key: as_float64(read_depth(frame), "scene depth")}

        d_est = torch.stack([_render_depth(renderer, pair.obj_id, R, t, K) for R, t in zip(pair.R_est, pair.t_est)])
        d_gt = torch.stack([_render_depth(renderer, pair.obj_id, R, t, K) for R, t in zip(pair.R_gt, pair.t_gt)])
        E, G = len(d_est), len(d_gt)
        errors = vsd(d_est.repeat_interleave(G, 0), d_gt.repeat(E, 1, 1), scene_depth[pair.frame_key], K,
                     float(record_field(models[pair.obj_id], "diameter")), delta)
        results[pair.record].errors["vsd"] = errors.reshape(E, G, -1).numpy()



def evaluate_bop(
    estimates: Sequence,
    frames: Sequence,
    models: Mapping[int, object],
    targets: Sequence,
    renderer=None,
    *,
    visib_gt_min: float = TOOLKIT_RULE,
    n_top: int = -1,
    image_width: int | None = None,
    depth_reader: Callable[[object], np.ndarray] | None = None,
    vsd_delta: float = VSD_DELTA,
    max_sym_disc_step: float = MAX_SYM_DISC_STEP,
) -> dict:
    """BOP'19 evaluation of pose estimates (ssd6d.data.bop types, or any objects/mappings with those fields).

    estimates: PoseEstimate(scene_id, im_id, obj_id, score, R, t [m]); frames: Frame(scene_id, im_id, K,
    rgb_path, depth_path, instances=(GtInstance(obj_id, R, t [m], visib_fract), ...)); models: obj_id ->
    ObjectModel(mesh [m], diameter [m], symmetries_discrete (S,4,4) [m], symmetries_continuous);
    targets: (scene_id, im_id, obj_id, inst_count) records of test_targets_bop19.json.
    renderer: ssd6d Renderer (``render([obj_id], R[None], t[None], K).depth``) for VSD; VSD also needs
    each target frame's depth: ``depth_reader(frame) -> (H, W) m`` (default ``frame.read_depth()``, used
    when every target frame has an existing ``depth_path``). image_width: for the MSPD normalisation; default read from each frame's RGB header.
    For toolkit-identical numbers pass meshes from models_eval/ (their vertices are the evaluated points).
    visib_gt_min: which GT is valid (module docstring): < 0 the toolkit rule (default), >= 0 the visib_fract rule.

    Returns a dict: AR, AR_VSD (None if not computed), AR_MSSD, AR_MSPD; vsd_computed; recalls
    (mssd (10,), mspd (10,), vsd (10, 10) tau x threshold or None); per_object {obj_id: {AR_*, targets}};
    targets_count (valid GT); visib_gt_min; estimates_evaluated; errors (per kept estimate: scene/im/obj ids, score and its lowest
    normalised error over valid GT, NaN without GT); notes (list of str).
    """
    frame_of = {(int(record_field(f, "scene_id")), int(record_field(f, "im_id"))): f for f in frames}
    missing = sorted({(int(record_field(t, "scene_id")), int(record_field(t, "im_id"))) for t in targets} - frame_of.keys())
    if missing:
        raise ValueError(f"targets refer to {len(missing)} images without a frame, e.g. (scene, im) = {missing[0]}")
    unknown_obj = sorted({int(record_field(t, "obj_id")) for t in targets} - {int(k) for k in models})
    if unknown_obj:
        raise ValueError(f"targets refer to objects without a model: {unknown_obj}")
    notes: list[str] = []
    kept = _kept_estimates(estimates, targets, n_top)

    # VSD is all-or-nothing: a VSD over part of the targets would not be comparable.
    read_depth = depth_reader or (lambda frame: frame.read_depth())
    vsd_reason = None if renderer is not None else "no renderer given"
    if renderer is not None and depth_reader is None:
        no_depth = [k for k in sorted({key[:2] for key in kept})
                    if not record_field(frame_of[k], "depth_path") or not Path(record_field(frame_of[k], "depth_path")).is_file()]
        if no_depth:
            vsd_reason = f"no depth image for {len(no_depth)} frame(s), e.g. (scene, im) = {no_depth[0]}"

    symmetries, points = {}, {}
    for obj_id in {int(record_field(t, "obj_id")) for t in targets}:
        model = models[obj_id]
        points[obj_id] = model_points(np.asarray(record_field(model, "mesh").vertices))
        symmetries[obj_id] = symmetry_transformations(
            record_field(model, "symmetries_discrete"), record_field(model, "symmetries_continuous") or (), max_sym_disc_step)

    results, pairs = _pair_estimates_with_gt(kept, targets, frame_of, visib_gt_min)
    widths = {key: image_width or _image_width(frame_of[key]) for key in {p.frame_key for p in pairs}}
    _fill_point_errors(results, pairs, models, points, symmetries, frame_of, widths)
    if vsd_reason is None:
        _fill_vsd(results, pairs, models, frame_of, renderer, read_depth, vsd_delta)

    recalls: dict[str, np.ndarray | None] = {}
    per_obj_ar: dict[int, dict] = defaultdict(dict)
    for name, ths in (("mssd", MSSD_THRESHOLDS), ("mspd", MSPD_THRESHOLDS)) + (
        (("vsd", VSD_THRESHOLDS),) if vsd_reason is None else ()
    ):
        recalls[name], per_obj = recall_per_threshold(results, name, ths)
        for obj_id, rec in per_obj.items():
            per_obj_ar[obj_id][f"AR_{name.upper()}"] = float(np.mean(rec))
    ar = {name: float(np.mean(rec)) for name, rec in recalls.items()}
    if vsd_reason is None:
        overall = float(np.mean([ar["vsd"], ar["mssd"], ar["mspd"]]))
    else:
        recalls["vsd"] = None
        overall = float(np.mean([ar["mssd"], ar["mspd"]]))
        notes.append(f"VSD not computed ({vsd_reason}); AR is the mean of AR_MSSD and AR_MSPD only and is not "
                     "comparable to BOP's AR.")
        for obj_ar in per_obj_ar.values():
            obj_ar["AR_VSD"] = None
    for obj_id, obj_ar in per_obj_ar.items():
        obj_ar["targets"] = int(sum(r.gt_valid.sum() for r in results if r.obj_id == obj_id))

    return {
        "AR": overall,
        "AR_VSD": ar.get("vsd"),
        "AR_MSSD": ar["mssd"],
        "AR_MSPD": ar["mspd"],
        "vsd_computed": vsd_reason is None,
        "recalls": recalls,
        "per_object": dict(sorted(per_obj_ar.items())),
        "targets_count": int(sum(r.gt_valid.sum() for r in results)),
        "visib_gt_min": float(visib_gt_min),
        "estimates_evaluated": int(sum(len(r.scores) for r in results)),
        "errors": _per_estimate_errors(results),
        "notes": notes,
    }


def _per_estimate_errors(results: Sequence[TargetErrors]) -> dict[str, np.ndarray]:
    """Lowest normalised error of each kept estimate over the valid GT of its target (for histograms)."""
    columns: dict[str, list] = defaultdict(list)
    for r in results:
        for i, score in enumerate(r.scores):
            columns["scene_id"].append(r.scene_id)
            columns["im_id"].append(r.im_id)
            columns["obj_id"].append(r.obj_id)
            columns["score"].append(score)
            for name in ("mssd", "mspd"):
                err = r.errors[name][i][r.gt_valid]
                columns[name].append(float(err.min()) if err.size else math.nan)
    return {k: np.asarray(v) for k, v in columns.items()}
