"""Refine a pool of pose hypotheses per detection, verify them all and keep the best one per detection.

Every detection brings P hypotheses (e.g. SSD-6D's top views x in-plane rotations); all N * P of an image
are refined as one batch and scored by ``verify_rgb`` or ``verify_rgbd``.
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera; see ``hypotheses``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from ssd6d.refine.config import RefineConfig
from ssd6d.refine.contour import refine_rgb
from ssd6d.refine.edges import image_edges
from ssd6d.refine.hypotheses import RefineResult, RefineStatus, check_depth, check_image
from ssd6d.refine.icp import refine_rgbd, scene_surface
from ssd6d.refine.occlusion import Hidden, hidden_regions, hidden_share
from ssd6d.refine.templates import Templates
from ssd6d.refine.verify import verify_rgb, verify_rgbd


@dataclass
class Selection:
    """The best hypothesis per detection, and every refined hypothesis.

    R: (N, 3, 3), t: (N, 3) metres, score: (N,) float64 verification score, index: (N,) long index of the
    chosen hypothesis in the pool, status: (N,) long ``RefineStatus`` of the chosen one.
    pool_R: (N, P, 3, 3), pool_t: (N, P, 3), pool_score: (N, P), pool_status: (N, P): all refined ones.
    kept: (N, P) long, which input hypothesis each refined one comes from (``preselect`` keeps the best
    verified P of a larger input pool; without it, 0 ... P - 1).
    """

    R: Tensor
    t: Tensor
    score: Tensor
    index: Tensor
    status: Tensor
    pool_R: Tensor
    pool_t: Tensor
    pool_score: Tensor
    pool_status: Tensor
    kept: Tensor


def _check_pool(R, t, obj_ids) -> tuple[Tensor, Tensor, list[int]]:
    R = torch.as_tensor(R, dtype=torch.float64)
    t = torch.as_tensor(t, dtype=torch.float64)
    obj_ids = [int(i) for i in obj_ids]
    if R.dim() != 4 or R.shape[0] != len(obj_ids) or R.shape[2:] != (3, 3) or t.shape != R.shape[:2] + (3,):
        raise ValueError(
            f"for {len(obj_ids)} detections expected R (N, P, 3, 3) and t (N, P, 3), "
            f"got {tuple(R.shape)} and {tuple(t.shape)}"
        )
    if R.shape[1] == 0:
        raise ValueError("each detection needs at least one hypothesis (P >= 1), got P = 0")
    return R, t, obj_ids


def depth_factors(search: float, step: float) -> Tensor:
    """The factors 1 - search ... 1 + search, ``step`` apart, 1 among them: (M,) float64."""
    half = round(search / step)
    return 1.0 + step * torch.arange(-half, half + 1, dtype=torch.float64)


def best_verified_depth(R: Tensor, t: Tensor, score: Tensor, scores, factors: Tensor) -> tuple[Tensor, Tensor]:
    """Each hypothesis R (N, 3, 3), t (N, 3) (verified ``score`` (N,) as it is) with t scaled by the factor
    of ``factors`` that ``scores(R, t, factors) -> (F, N)`` rates best (ties keep the smaller change): returns
    (t, score)."""
    order = sorted((f for f in factors.tolist() if f != 1.0), key=lambda f: abs(f - 1.0))
    if not order or not len(t):
        return t.clone(), score.clone()
    candidates = torch.tensor([1.0, *order], dtype=t.dtype)
    rated = torch.cat([score[None], scores(R, t, candidates[1:])])  # (1 + F, N): as it is first
    best = rated.argmax(0)  # the first of the best: the smallest change among ties
    return t * candidates[best][:, None], rated.gather(0, best[None])[0]


def refine_and_select(
    image: Tensor,
    K: Tensor,
    R: Tensor,
    t: Tensor,
    obj_ids: Sequence[int],
    templates: Templates,
    config: RefineConfig = RefineConfig(),
    depth: Tensor | None = None,
    hidden: Tensor | None = None,
    detection_scores: Tensor | None = None,
) -> Selection:
    """Refine (``config.mode`` none, rgb or rgbd), score (``config.verify``) and select hypothesis pools.

    Args:
        image: (3, H, W) RGB in [0, 1]. K: (3, 3). R: (N, P, 3, 3), t: (N, P, 3): P hypotheses for each of
            N detections. obj_ids: N object ids (one per detection) of ``templates``.
        config: ``RefineConfig``; with ``keep_input`` the input poses are scored too and each hypothesis keeps
            its refined pose only where that scores at least as well (a refinement pulled onto clutter is
            undone).
        depth: (H, W) metres, required by mode or verify "rgbd".
        hidden: (N, H, W) bool, regions hidden from each detection (``occlusion.hidden_regions``): its contour
            points there are left out of the RGB refinement and verification.
        detection_scores: (N,) the detections' scores, which ``config.occlusion``'s second pass needs (it is
            skipped without them).
        With ``config.depth_search`` each hypothesis refined by mode "rgb" then takes the depth (along its
        ray) that verifies best (rgbd's ICP measures depth; mode "none" keeps the input poses as they are), and
        with ``config.polish`` each chosen one is polished on sharper edges (its score, which rescoring reads,
        stays that of the pool's search).
    Returns:
        Selection. A hypothesis whose refinement failed keeps its input pose and flag and competes with
        its verification score like the others.
    """
    mode = config.mode
    verify = config.verify or ("rgbd" if depth is not None else "rgb")
    if depth is None and "rgbd" in (mode, verify):
        raise ValueError(f"refine mode {mode!r}, verify {verify!r} needs a depth map, got depth=None")
    R, t, obj_ids = _check_pool(R, t, obj_ids)
    R_in, t_in = R, t
    n, p = R.shape[:2]
    image = check_image(image)
    # the scene's edges and depth surface are computed once and shared by refinement and both verifications
    edges = image_edges(image, config.edge_sigma) if "rgb" in (mode, verify) else None
    scene = None
    if "rgbd" in (mode, verify):
        depth = check_depth(depth)
        scene = scene_surface(depth, torch.as_tensor(K, dtype=torch.float64).reshape(3, 3), config.max_depth_jump)

    def hidden_from(count: int) -> Hidden | None:
        """the regions hidden from ``count`` hypotheses, each detection's in a row"""
        return None if hidden is None else Hidden(hidden, torch.arange(n).repeat_interleave(count // max(n, 1)))

    def scores(R_: Tensor, t_: Tensor, factors: Tensor | None = None) -> Tensor:
        """(N,), or with depth ``factors`` (F,) (F, N) with t scaled by each"""
        ids = [obj_id for obj_id in obj_ids for _ in range(len(R_) // max(n, 1))]  # the pool, or its preselection
        if verify == "rgb":
            return verify_rgb(image, K, R_, t_, ids, templates, config.scores, edges=edges, depth_factors=factors,
                              hidden=hidden_from(len(R_)))
        if factors is not None:
            return torch.stack([scores(R_, t_ * f) for f in factors.tolist()])
        return verify_rgbd(depth, K, R_, t_, ids, templates, config.scores, config.max_depth_jump, scene)

    kept = torch.arange(p).expand(n, p)
    if mode != "none" and 0 < config.preselect < p:
        R, t, kept = preselected(R, t, scores, config)
        p = config.preselect
    flat_ids = [obj_id for obj_id in obj_ids for _ in range(p)]
    flat_R, flat_t = R.reshape(n * p, 3, 3), t.reshape(n * p, 3)
    if mode == "rgb":
        refined = refine_rgb(image, K, flat_R, flat_t, flat_ids, templates, config.rgb, edges=edges,
                             hidden=hidden_from(n * p))
    elif mode == "rgbd":
        refined = refine_rgbd(depth, K, flat_R, flat_t, flat_ids, templates, config.rgbd, config.max_depth_jump,
                              scene)
    else:
        zeros = torch.zeros(n * p, dtype=torch.long)
        refined = RefineResult(flat_R, flat_t, zeros + RefineStatus.OK, zeros, zeros.double())

    score = scores(refined.R, refined.t)
    if config.keep_input and mode != "none":
        input_score = scores(flat_R, flat_t)
        worse = input_score > score
        refined.R = torch.where(worse[:, None, None], flat_R, refined.R)
        refined.t = torch.where(worse[:, None], flat_t, refined.t)
        score = torch.maximum(score, input_score)
    if config.depth_search and mode == "rgb":  # ICP measures depth itself
        refined.t, score = best_verified_depth(refined.R, refined.t, score, scores,
                                               depth_factors(config.depth_search, config.depth_step))
    pool_R, pool_t = refined.R.reshape(n, p, 3, 3), refined.t.reshape(n, p, 3)
    pool_score, pool_status = score.reshape(n, p), refined.status.reshape(n, p)
    index = pool_score.argmax(1)
    rows = torch.arange(n)
    if config.polish.active and mode == "rgb" and n:
        pool_R, pool_t = pool_R.clone(), pool_t.clone()
        pool_R[rows, index], pool_t[rows, index] = polished(image, K, pool_R[rows, index], pool_t[rows, index],
                                                            obj_ids, templates, config, hidden_from(n))
    selection = Selection(pool_R[rows, index], pool_t[rows, index], pool_score[rows, index], index,
                          pool_status[rows, index], pool_R, pool_t, pool_score, pool_status, kept)
    if config.occlusion.active and mode == "rgb" and hidden is None and detection_scores is not None and n > 1:
        selection = _occlusion_pass(image, K, R_in, t_in, obj_ids, templates, config, selection, detection_scores)
    return selection


def _occlusion_pass(image: Tensor, K: Tensor, R: Tensor, t: Tensor, obj_ids: list[int], templates: Templates,
                    config: RefineConfig, selection: Selection, detection_scores: Tensor) -> Selection:
    """``selection`` with the pools of the detections that others hide (``config.occlusion``) refined and
    verified again from R (N, P, 3, 3), t (N, P, 3) with their hidden contour points left out."""
    occlusion, K = config.occlusion, torch.as_tensor(K, dtype=torch.float64).reshape(3, 3)
    scores = detection_scores.double() * (selection.score if config.rescore else 1.0)
    hidden = hidden_regions(templates, obj_ids, selection.R, selection.t, scores, K, tuple(image.shape[1:]),
                            occlusion.min_score, occlusion.depth_margin, occlusion.max_cover, occlusion.closing)
    share = hidden_share(templates, obj_ids, selection.R, selection.t, K, hidden)
    again = (share >= occlusion.min_hidden).nonzero()[:, 0]
    if not len(again):
        return selection
    redone = refine_and_select(image, K, R[again], t[again], [obj_ids[i] for i in again.tolist()], templates,
                               config, hidden=hidden[again])
    merged = {}
    for f in fields(Selection):
        value = getattr(selection, f.name).clone()
        value[again] = getattr(redone, f.name).to(value.dtype)
        merged[f.name] = value
    return Selection(**merged)


def preselected(R: Tensor, t: Tensor, scores, config: RefineConfig) -> tuple[Tensor, Tensor, Tensor]:
    """The ``config.preselect`` hypotheses of each detection's pool R (N, P, 3, 3), t (N, P, 3) that verify
    best as they are (``scores(R (M, 3, 3), t (M, 3)) -> (M,)``), each at its best-verified depth of a coarse
    search (1 +- depth_search in ``preselect_depth_step`` steps; a box's depth is off by ~10 %, and an outline
    at the wrong scale scores low whatever its rotation). Returns R, t (N, k, ...) (t at that depth, so the
    refinement starts there) and kept (N, k) long indices into P, best first."""
    n, p = R.shape[:2]
    flat_R, flat_t = R.reshape(n * p, 3, 3), t.reshape(n * p, 3)
    score = scores(flat_R, flat_t)
    if config.depth_search:
        flat_t, score = best_verified_depth(flat_R, flat_t, score, scores,
                                            depth_factors(config.depth_search, config.preselect_depth_step))
    kept = score.reshape(n, p).topk(config.preselect, dim=1).indices
    rows = torch.arange(n)[:, None]
    return R[rows, kept], flat_t.reshape(n, p, 3)[rows, kept], kept


def polished(image: Tensor, K: Tensor, R: Tensor, t: Tensor, obj_ids: Sequence[int], templates: Templates,
             config: RefineConfig, hidden: Hidden | None = None) -> tuple[Tensor, Tensor]:
    """Poses R (N, 3, 3), t (N, 3) polished as ``config.polish`` says (``PolishConfig``): the depth along each
    ray that verifies best on sharper edges, then a narrower RGB refinement kept where it verifies as well
    (``hidden``: regions hidden from each pose, as in ``refine_and_select``)."""
    polish, obj_ids = config.polish, list(obj_ids)
    edges = image_edges(image, polish.edge_sigma)
    verify = replace(config.scores, full_magnitude=polish.full_magnitude)

    def scores(R_: Tensor, t_: Tensor, factors: Tensor | None = None) -> Tensor:
        return verify_rgb(image, K, R_, t_, obj_ids, templates, verify, edges=edges, depth_factors=factors,
                          hidden=hidden)

    if polish.depth_search:
        t, _ = best_verified_depth(R, t, scores(R, t), scores, depth_factors(polish.depth_search, polish.depth_step))
    if polish.n_rounds:
        rgb = replace(config.rgb, n_rounds=polish.n_rounds, search_radius=polish.search_radius,
                      robust_scale=polish.robust_scale)
        refined = refine_rgb(image, K, R, t, obj_ids, templates, rgb, edges=edges, hidden=hidden)
        better = scores(refined.R, refined.t) >= scores(R, t)
        R = torch.where(better[:, None, None], refined.R.to(R), R)
        t = torch.where(better[:, None], refined.t.to(t), t)
    return R, t
