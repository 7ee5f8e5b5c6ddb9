"""Occlusion: silhouettes of chosen poses, which detections hide which, and the second pass that leaves the hidden
contour out of refinement and verification."""

from dataclasses import fields, replace

import numpy as np
import torch

from refine.refine_scenes import HEIGHT, OBJ_IDS, WIDTH, K, perturb
from ssd6d.refine import RefineConfig, refine_and_select
from ssd6d.refine.config import OcclusionConfig, PolishConfig
from ssd6d.refine.occlusion import Hidden, hidden_regions, hidden_share, occluders, silhouettes
from ssd6d.refine.verify import verify_rgb

K64 = torch.as_tensor(K, dtype=torch.float64)


def test_silhouettes_match_the_rendered_masks(make_scene, refine_templates):
    rng = np.random.default_rng(3)
    for obj_id in OBJ_IDS:
        scene = make_scene(rng, obj_id)
        R, t = torch.as_tensor(scene.R)[None], torch.as_tensor(scene.t)[None]
        mask = silhouettes(refine_templates, [obj_id], R, t, K64, (HEIGHT, WIDTH))[0]
        render = make_scene.depth_renderer.render([obj_id], scene.R[None], scene.t[None], K, rgb=False)
        truth = torch.from_numpy(render.masks_full[0])
        iou = (mask & truth).sum() / (mask | truth).sum()
        assert iou > 0.9, (obj_id, float(iou))


def test_occluders_are_nearer_strong_enough_and_never_themselves():
    z = torch.tensor([1.0, 0.8, 0.99, 0.5])
    scores = torch.tensor([0.9, 0.9, 0.9, 0.1])
    hides = occluders(z, scores, min_score=0.3, depth_margin=0.02)
    # 1 hides 0 (20 % nearer); 2 is within the 2 % margin of 0; 3 is nearest but scored below 0.3
    assert hides.tolist() == [[False, True, False, False], [False, False, False, False],
                              [False, True, False, False], [False, False, False, False]]


def test_hidden_regions_take_the_nearer_silhouette_but_not_a_duplicate(make_scene, refine_templates):
    scene = make_scene(np.random.default_rng(5), 9)
    R = torch.as_tensor(scene.R)[None].expand(3, 3, 3)
    near = torch.as_tensor(scene.t) * torch.tensor([1.0, 1.0, 0.8]) + torch.tensor([0.045, 0.0, 0.0])
    # far, near (covering part of it) and a duplicate of far 0.1 % nearer (covering all of it)
    t = torch.stack([torch.as_tensor(scene.t), near, torch.as_tensor(scene.t) * 0.999])
    ids, scores, size = [9, 9, 9], torch.ones(3), (HEIGHT, WIDTH)
    hidden = hidden_regions(refine_templates, ids, R, t, scores, K64, size, 0.3, 0.0005, max_cover=0.5)
    masks = silhouettes(refine_templates, ids, R, t, K64, size)
    assert torch.equal(hidden[0], masks[1])  # the near one hides the far one, its duplicate does not
    assert not hidden[1].any()  # nothing is nearer than the near one
    assert torch.equal(hidden[2], masks[1])  # the far one is behind the duplicate
    share = hidden_share(refine_templates, ids, R, t, K64, hidden)
    assert 0.1 < share[0] < 0.9 and share[1] == 0
    everything = hidden_regions(refine_templates, ids, R, t, scores, K64, size, 0.3, 0.0005, max_cover=1.0)
    assert torch.equal(everything[0], masks[1] | masks[2])  # up to covering all of it, the duplicate counts
    assert not hidden_regions(refine_templates, ids, R, t, scores, K64, size, 0.3, 0.5, max_cover=1.0).any()


def test_hidden_points_do_not_count_in_the_verification(make_scene, refine_templates):
    scene = make_scene(np.random.default_rng(7), 5)
    R, t = torch.as_tensor(scene.R)[None], torch.as_tensor(scene.t)[None]
    mask = silhouettes(refine_templates, [5], R, t, K64, (HEIGHT, WIDTH))[0]
    columns = mask.any(0).nonzero()[:, 0]
    cover = torch.zeros(HEIGHT, WIDTH, dtype=torch.bool)
    cover[:, int(columns.float().mean()):] = True  # the right half of the image: flat grey over the object
    image = torch.where(cover, torch.tensor(0.5), scene.image)
    plain = verify_rgb(image, K, R, t, [5], refine_templates)
    hidden = Hidden(cover[None], torch.zeros(1, dtype=torch.long))
    aware = verify_rgb(image, K, R, t, [5], refine_templates, hidden=hidden)
    clean = verify_rgb(scene.image, K, R, t, [5], refine_templates)
    assert plain < 0.7 * clean  # half the outline lies on flat grey and scores 0 ...
    assert aware > 0.8 * clean  # ... and left out, the rest scores as on the clean image
    everything = Hidden(torch.ones(1, HEIGHT, WIDTH, dtype=torch.bool), torch.zeros(1, dtype=torch.long))
    assert verify_rgb(image, K, R, t, [5], refine_templates, hidden=everything) == 0


def test_the_second_pass_redoes_only_the_hidden_detections(make_scene, refine_templates):
    rng = np.random.default_rng(11)
    scene = make_scene(rng, 9)
    R0, t0 = perturb(rng, scene.R, scene.t, 3)
    near = scene.t * np.array([1.0, 1.0, 0.75]) + np.array([0.07, 0.0, 0.0])  # covers ~40 % of it, refined
    R1, t1 = perturb(rng, scene.R, near, 3)
    R, t = torch.as_tensor(np.stack([R0, R1])), torch.as_tensor(np.stack([t0, t1]))
    scores = torch.tensor([0.9, 0.9])
    off = RefineConfig(polish=PolishConfig(n_rounds=0))
    on = replace(off, occlusion=OcclusionConfig(active=True, min_score=0.0, min_hidden=0.05))
    first = refine_and_select(scene.image, K, R, t, [9, 9], refine_templates, off, detection_scores=scores)
    second = refine_and_select(scene.image, K, R, t, [9, 9], refine_templates, on, detection_scores=scores)
    c = on.occlusion
    hidden = hidden_regions(refine_templates, [9, 9], first.R, first.t, scores, K64, (HEIGHT, WIDTH), c.min_score,
                            c.depth_margin, c.max_cover, c.closing)
    assert hidden_share(refine_templates, [9, 9], first.R, first.t, K64, hidden)[0] >= 0.05 and not hidden[1].any()
    again = refine_and_select(scene.image, K, R[:1], t[:1], [9], refine_templates, off, hidden=hidden[:1])
    for f in fields(first):
        torch.testing.assert_close(getattr(second, f.name)[1], getattr(first, f.name)[1])  # the near one: as it was
        torch.testing.assert_close(getattr(second, f.name)[0], getattr(again, f.name)[0].to(getattr(second, f.name)))
    assert not torch.equal(second.pool_score[0], first.pool_score[0])  # the far one verified with its hidden part out
    # without the detections' scores (or with the pass off) nothing is redone
    unscored = refine_and_select(scene.image, K, R, t, [9, 9], refine_templates, on)
    torch.testing.assert_close(unscored.pool_t, first.pool_t)
