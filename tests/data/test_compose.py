"""Composed training scenes (ssd6d.data.compose) against full renders, labels and determinism."""

import math

import numpy as np
import pytest
import torch

from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.data.backgrounds import BackgroundPool, background_tensor
from ssd6d.data.bop import load_models
from ssd6d.data.compose import CompositionConfig, SceneComposer, homography_area_scale
from ssd6d.data.dataset import PoseLabeler
from ssd6d.geometry.rotation import geodesic_angle, ray_rotation, rotation_from_view_inplane
from ssd6d.geometry.views import ViewConfig
from ssd6d.infer.pool import hypothesis_pool
from ssd6d.infer.reference_table import ReferenceTable
from ssd6d.render.view_bank import ViewBankConfig, render_view_bank
from ssd6d.training.batches import ComposedBatches

S = 480  # a 480 x 480 image with the Kinect focal length: objects ~100 px across, so IoU sees the geometry
K = torch.tensor([[572.4114, 0.0, 239.5], [0.0, 573.57043, 239.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
BANK_DISTANCE = 0.4
ASYMMETRIC = (1, 9)  # ape, duck (glue, 11, is symmetric)


@pytest.fixture(scope="module")
def models():
    return load_models(LMO_DEMO_ROOT)


@pytest.fixture(scope="module")
def composer(models):
    """Level-0 views (6 on the hemisphere), one light, crops of 192 px at 0.4 m; labels at level 0."""
    bank = render_view_bank({i: m.mesh for i, m in models.items()},
                            ViewBankConfig(view_level=0, distances=(BANK_DISTANCE,), crop_size=192, num_lights=1),
                            progress=False)
    labeler = PoseLabeler(models, ViewConfig(0, True, -30.0, 30.0, 15.0))
    config = CompositionConfig(image_size=S, max_objects=3, distance_range=(0.35, 0.5), inplane_min_deg=-30,
                               inplane_max_deg=30, min_visib_pixels=50)
    return SceneComposer(bank, labeler, background_tensor(BackgroundPool(), 96, max_images=3), K, config)


def _ray_through(u: float, v: float, distance: float) -> torch.Tensor:
    ray = torch.linalg.solve(K, torch.tensor([u, v, 1.0], dtype=torch.float64))
    return ray / ray.norm() * distance


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def full_render_ious(models, composer):
    """Mask IoU of warped bank crops against direct renders of the same pose, at the image centre and near
    a corner (~30 deg off axis), at the bank's distance and 20 % nearer (the distance is then a scale)."""
    from ssd6d.render.renderer import Renderer

    ious = {}
    with Renderer({i: m.mesh for i, m in models.items()}, S, S) as renderer:
        for where, (u, v) in {"centre": (239.5, 239.5), "corner": (60.0, 70.0)}.items():
            for name, distance in {"bank distance": BANK_DISTANCE, "0.8 x bank distance": 0.8 * BANK_DISTANCE}.items():
                values = []
                for o, obj_id in enumerate(composer.bank.obj_ids):
                    n = len(composer.bank.views)
                    t = _ray_through(u, v, distance).expand(n, 3)
                    pose = composer.place(torch.full((n,), o), torch.arange(n), torch.zeros(n, dtype=torch.long),
                                          torch.full((n,), math.radians(20.0), dtype=torch.float64), t)
                    warped = composer.warp(pose, torch.arange(n))[:, 3].numpy() > 0.5
                    for i in range(n):
                        direct = renderer.render([obj_id], pose["R"][i : i + 1], t[i : i + 1], K, rgb=False)
                        values.append(_iou(warped[i], direct.masks_visib[0]))
                ious[where, name] = np.array(values)
                print(f"{where}, {name}: mask IoU mean {values and np.mean(values):.4f} min {np.min(values):.4f}")
    return ious


def test_composed_masks_agree_with_full_renders(full_render_ious):
    for where in ("centre", "corner"):
        assert full_render_ious[where, "bank distance"].min() >= 0.97, where
        # 20 % off the bank distance, the distance is a scale (weak perspective): measured here mean 0.98,
        # min 0.945; several bank_distances bound it
        assert full_render_ious[where, "0.8 x bank distance"].mean() >= 0.97, where
        assert full_render_ious[where, "0.8 x bank distance"].min() >= 0.93, where


def test_the_corner_needs_the_homography_not_a_shift(models, composer):
    """Contrast: the same crop pasted with a plain shift and scale (no camera turn) fits the corner worse."""
    from ssd6d.render.renderer import Renderer

    o, obj_id = 1, composer.bank.obj_ids[1]
    n = len(composer.bank.views)
    t = _ray_through(60.0, 70.0, BANK_DISTANCE).expand(n, 3)
    pose = composer.place(torch.full((n,), o), torch.arange(n), torch.zeros(n, dtype=torch.long),
                          torch.zeros(n, dtype=torch.float64), t)
    exact = composer.warp(pose, torch.arange(n))[:, 3].numpy() > 0.5
    on_axis = composer.place(pose["obj"], pose["view"], pose["light"], torch.zeros(n, dtype=torch.float64),
                             torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) * t.norm(dim=-1, keepdim=True))
    shift = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
    shift[:, :2, 2] = (t[:, :2] / t[:, 2:]) * K.diagonal()[:2]  # move the image centre onto the projected t
    shifted = dict(pose, H=shift @ on_axis["H"])
    pasted = composer.warp(shifted, torch.arange(n))[:, 3].numpy() > 0.5
    with Renderer({obj_id: models[obj_id].mesh}, S, S) as renderer:
        direct = [renderer.render([obj_id], pose["R"][i : i + 1], t[i : i + 1], K, rgb=False).masks_visib[0]
                  for i in range(n)]
    iou_exact = np.mean([_iou(exact[i], direct[i]) for i in range(n)])
    iou_shift = np.mean([_iou(pasted[i], direct[i]) for i in range(n)])
    print(f"corner: homography IoU {iou_exact:.4f}, shift IoU {iou_shift:.4f}")
    assert iou_exact > iou_shift + 0.03


def test_visible_fraction_estimates_the_silhouette_beyond_the_border(composer):
    n = len(composer.bank.views)
    o = torch.zeros(n, dtype=torch.long)
    inside = composer.place(o, torch.arange(n), o, torch.zeros(n, dtype=torch.float64),
                            torch.tensor([[0.0, 0.0, BANK_DISTANCE]], dtype=torch.float64).expand(n, 3))
    pixels = (composer.warp(inside, torch.arange(n))[:, 3] > 0.5).flatten(1).sum(1).float()
    crop_centre = composer.bank.K[0, 0, :2, 2].expand(n, 2)
    estimate = composer.area[0, :, 0] * homography_area_scale(inside["H"], crop_centre).float()
    assert torch.allclose(pixels, estimate, rtol=0.03), (pixels, estimate)


def test_labels_round_trip_through_the_pool(models, composer):
    """Each composed instance's labels, decoded by the pool with the off-axis correction, give back the
    pose it was made from within half an in-plane bin (the bank's views are the label views here)."""
    generator = torch.Generator().manual_seed(0)
    _, ground_truth = composer.compose(generator, 6)
    labeler = composer.labeler
    tables = {o: ReferenceTable.build(torch.as_tensor(models[o].mesh.vertices), labeler.views, labeler.inplanes)
              for o in labeler.obj_ids}
    checked = 0
    for gt in ground_truth:
        for i in range(len(gt["labels"])):
            obj_id = int(gt["obj_ids"][i])
            if obj_id not in ASYMMETRIC:
                continue
            V, R_bins = len(labeler.views), len(labeler.inplanes)
            table = tables[obj_id]
            pool = hypothesis_pool(
                gt["boxes"][i : i + 1].double(), K[None], torch.zeros(1, dtype=torch.long),
                torch.nn.functional.one_hot(gt["views"][i : i + 1], V).double() * 20,
                torch.nn.functional.one_hot(gt["inplanes"][i : i + 1], R_bins).double() * 20,
                table.rotations, table.diag[None], table.centre_offset[None], torch.ones(1, V, dtype=torch.bool),
                top_views=1, top_inplanes=1, off_axis=True)
            angle = math.degrees(geodesic_angle(pool.R[0, 0], gt["R"][i].double()))
            assert angle <= 7.5 + 0.5, (obj_id, angle)
            checked += 1
    assert checked >= 4


def test_labels_name_the_bank_view_and_the_nearest_inplane_bin(composer):
    generator = torch.Generator().manual_seed(1)
    pose = composer.sample_poses(generator, 64)
    keep = torch.tensor([composer.bank.obj_ids[o] in ASYMMETRIC for o in pose["obj"]])
    obj_ids = [composer.bank.obj_ids[o] for o in pose["obj"][keep]]
    views, inplanes = composer.labeler(obj_ids, pose["R"][keep], pose["t"][keep])
    assert torch.equal(views, pose["view"][keep])  # bank views at the label level are label views
    on_axis = ray_rotation(pose["t"][keep]).transpose(-1, -2) @ pose["R"][keep]
    labelled = rotation_from_view_inplane(composer.labeler.views[views], composer.labeler.inplanes[inplanes])
    assert math.degrees(geodesic_angle(on_axis, labelled).max()) <= 7.5 + 1e-6


def test_batches_are_a_function_of_seed_rank_and_step(composer):
    priors = torch.tensor([[0.0, 0.0, 100.0, 100.0], [100.0, 100.0, 300.0, 300.0]])
    batches = ComposedBatches(composer, priors, batch_size=2, seed=3, prefetch=False)
    first, again = batches.batch(5), batches.batch(5)
    assert torch.equal(first.images, again.images)
    assert all(torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["views"], b["views"])
               for a, b in zip(first.ground_truth, again.ground_truth))
    assert not torch.equal(first.images, batches.batch(6).images)
    other_rank = ComposedBatches(composer, priors, batch_size=2, seed=3, rank=1, prefetch=False)
    assert not torch.equal(first.images, other_rank.batch(5).images)
    prefetched = ComposedBatches(composer, priors, batch_size=2, seed=3, prefetch=True)(first_step=5)
    assert torch.equal(next(prefetched).images, first.images)  # the stream resumes at its step
    assert torch.equal(next(prefetched).images, batches.batch(6).images)
    prefetched.close()


def test_composed_ground_truth_is_consistent(composer):
    generator = torch.Generator().manual_seed(2)
    images, ground_truth = composer.compose(generator, 8)
    assert images.shape == (8, 3, S, S) and 0 <= images.min() and images.max() <= 1
    count = 0
    for gt in ground_truth:
        boxes = gt["boxes"]
        assert ((boxes[:, 2:] > boxes[:, :2]).all() and (boxes >= 0).all() and (boxes <= S).all())
        assert (gt["visib_fract"] >= composer.config.min_visib_fract).all() and (gt["visib_fract"] <= 1).all()
        assert torch.equal(gt["labels"], composer.labeler.class_index(gt["obj_ids"].tolist()))
        count += len(boxes)
    assert count >= 8


def test_area_scale_against_hand_values():
    H = torch.tensor([[[2.0, 0.0, 5.0], [0.0, 3.0, 1.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    assert homography_area_scale(H, torch.tensor([[4.0, 4.0]], dtype=torch.float64)).item() == pytest.approx(6.0)
    # a projective one against a finite-difference Jacobian
    H = torch.tensor([[[1.1, 0.1, 3.0], [-0.2, 0.9, 2.0], [1e-3, 2e-3, 1.0]]], dtype=torch.float64)
    p = torch.tensor([10.0, 20.0], dtype=torch.float64)

    def f(q):
        x = H[0] @ torch.cat([q, torch.ones(1, dtype=torch.float64)])
        return x[:2] / x[2]

    jacobian = torch.autograd.functional.jacobian(f, p)
    assert homography_area_scale(H, p[None]).item() == pytest.approx(torch.linalg.det(jacobian).abs().item(), rel=1e-9)



# --- domain randomization: backgrounds and distractors, on small images (fast) ---

SMALL = 96
K_SMALL = torch.diag(torch.tensor([SMALL / S, SMALL / S, 1.0], dtype=torch.float64)) @ K


def _small(composer, backgrounds=None, cls=SceneComposer, **fields):
    """A composer of the fixture's bank and labeler at 96 px (objects ~20 px across)."""
    config = CompositionConfig(image_size=SMALL, max_objects=3, distance_range=(0.35, 0.5), inplane_min_deg=-30,
                               inplane_max_deg=30, min_visib_pixels=20, **fields)
    return cls(composer.bank, composer.labeler, composer.backgrounds if backgrounds is None else backgrounds,
               K_SMALL, config)


def test_procedural_backgrounds_use_no_photo(composer):
    black = torch.zeros(2, 3, 32, 32, dtype=torch.uint8)
    photos = _small(composer, black, procedural_background_p=0.0, background_color_jitter=0.0)
    assert torch.equal(photos.backgrounds_batch(torch.Generator().manual_seed(0), 6), torch.zeros(6, 3, SMALL, SMALL))
    textures = _small(composer, black, procedural_background_p=1.0, background_color_jitter=0.0)
    backgrounds = textures.backgrounds_batch(torch.Generator().manual_seed(0), 6)
    assert backgrounds.shape == (6, 3, SMALL, SMALL) and backgrounds.min() >= 0 and backgrounds.max() <= 1
    assert (backgrounds.mean((1, 2, 3)) > 0.02).all()  # every image a texture, none a (black) photo
    assert backgrounds.mean((2, 3)).std(0).min() > 0.05  # of different colours
    images, _ = textures.compose(torch.Generator().manual_seed(0), 4)  # distractors filled with textures too
    assert (images.mean((1, 2, 3)) > 0.02).all()


def test_background_colour_jitter_shifts_gain_and_tint(composer):
    grey = torch.full((2, 3, 32, 32), 128, dtype=torch.uint8)
    plain = _small(composer, grey, procedural_background_p=0.0, background_color_jitter=0.0)
    assert torch.allclose(plain.backgrounds_batch(torch.Generator().manual_seed(1), 4), torch.tensor(128 / 255))
    j = 0.3
    jittered = _small(composer, grey, procedural_background_p=0.0, background_color_jitter=j)
    colours = jittered.backgrounds_batch(torch.Generator().manual_seed(1), 64)
    assert torch.allclose(colours, colours[:, :, :1, :1].expand_as(colours), atol=1e-6)  # a flat photo stays flat
    colours = colours[:, :, 0, 0]
    assert colours.min() >= 128 / 255 * (1 - j) * (1 - j / 3) - 1e-6
    assert colours.max() <= 128 / 255 * (1 + j) * (1 + j / 3) + 1e-6
    assert colours.mean(1).std() > 0.05  # gain varies per image
    assert (colours - colours.mean(1, keepdim=True)).abs().max() > 0.03  # and the tint per channel


WALL_DISTANCE = 0.42  # metres, amid the objects' (0.35, 0.5)
WALL_COLOUR = 0.25


class _LeftWall(SceneComposer):
    """One opaque distractor over the left half of every image at WALL_DISTANCE; it draws no random number,
    so the objects are those of the composer without distractors under the same seed."""

    def sample_distractors(self, generator, batch_size):
        return torch.full((batch_size, 1), WALL_DISTANCE, dtype=torch.float64)

    def distractors(self, generator, n):
        alpha = torch.zeros(n, 1, SMALL, SMALL)
        alpha[..., : SMALL // 2] = 1
        return torch.cat([WALL_COLOUR * alpha.expand(n, 3, -1, -1), alpha], 1)


@pytest.mark.parametrize("box", ["whole", "visible"])
def test_distractors_occlude_objects_and_are_not_labelled(composer, box):
    plain = _small(composer, max_distractors=0, box=box)
    walled = _small(composer, cls=_LeftWall, max_distractors=0, box=box)
    _, before = plain.compose(torch.Generator().manual_seed(3), 16)
    images1, after = walled.compose(torch.Generator().manual_seed(3), 16)
    dropped = near = far = 0
    for gt0, gt1 in zip(before, after):
        assert len(gt1["boxes"]) <= len(gt0["boxes"])  # the wall is no instance
        for i in range(len(gt0["boxes"])):
            match = (gt1["t"] == gt0["t"][i]).all(1).nonzero()[:, 0]
            behind = gt0["t"][i].norm() > WALL_DISTANCE
            if not behind:  # in front of the wall: as without it
                assert len(match) == 1
                k = int(match[0])
                assert torch.equal(gt1["boxes"][k], gt0["boxes"][i])
                assert gt1["visib_fract"][k] == gt0["visib_fract"][i]
                near += 1
            elif gt0["boxes"][i, 2] <= SMALL // 2:  # behind the wall, wholly in the left half: hidden
                assert len(match) == 0
                dropped += 1
            elif len(match) and gt0["boxes"][i, 0] < SMALL // 2:  # partly behind it, kept: its right part seen
                k = int(match[0])
                if box == "whole":  # the box of the whole object, hidden part and all
                    assert torch.equal(gt1["boxes"][k], gt0["boxes"][i])
                else:  # the box of what is seen
                    assert gt1["boxes"][k, 0] >= SMALL // 2
                assert gt1["visib_fract"][k] <= gt0["visib_fract"][i] + 1e-6
                assert gt1["visib_fract"][k] >= walled.config.min_visib_fract
                far += 1
    print("dropped, near, far", dropped, near, far)
    assert dropped >= 1 and near >= 1 and far >= 1, (dropped, near, far)
    left = images1[..., : SMALL // 2]
    assert (left == WALL_COLOUR).float().mean() > 0.5  # the wall is seen, no background behind it


def test_random_distractors_are_premultiplied_layers(composer):
    layers = _small(composer).distractors(torch.Generator().manual_seed(4), 5)
    rgb, alpha = layers[:, :3], layers[:, 3:]
    assert layers.shape == (5, 4, SMALL, SMALL) and alpha.min() >= 0 and alpha.max() <= 1
    assert (rgb <= alpha + 1e-6).all() and (rgb >= 0).all()
    assert (alpha.flatten(1).amax(1) == 1).all()


def test_randomized_batches_are_a_function_of_the_generator(composer):
    composer_on = _small(composer, procedural_background_p=0.5, max_distractors=3)
    first, gt_first = composer_on.compose(torch.Generator().manual_seed(5), 6)
    again, gt_again = composer_on.compose(torch.Generator().manual_seed(5), 6)
    assert torch.equal(first, again)
    assert all(torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["t"], b["t"]) for a, b in zip(gt_first, gt_again))
    assert not torch.equal(first, composer_on.compose(torch.Generator().manual_seed(6), 6)[0])


@pytest.mark.parametrize("field, value, message", [
    ("background_color_jitter", 1.0, "background_color_jitter must be in"),
    ("procedural_background_p", 1.5, "procedural_background_p must be in"),
    ("max_distractors", -1, "max_distractors must be >= 0"),
    ("distractor_size", (0.4, 0.1), "distractor_size must be"),
    ("box", "amodal", "box must be one of"),
])
def test_randomization_settings_are_checked(field, value, message):
    with pytest.raises(ValueError, match=message):
        CompositionConfig(image_size=64, **{field: value})


def test_clustered_images_gather_their_objects_around_one_point(composer):
    """cluster_p = 1: each image's objects lie about one point, each off it by a normal of cluster_spread of
    the side per axis (so two are off each other by sqrt(2) times that); cluster_p = 0.5: about half the
    images are gathered."""
    spread = 0.05

    def offsets(cluster_p, seed=7, images=200, group=3):
        c = _small(composer, cluster_p=cluster_p, cluster_spread=spread)
        t = c.sample_poses(torch.Generator().manual_seed(seed), images * group, group=group)["t"]
        pixels = (t @ c.K.T)[:, :2] / t[:, 2:]
        return (pixels.reshape(images, group, 2)[:, 1:] - pixels.reshape(images, group, 2)[:, :1]) / SMALL

    gathered = offsets(1.0)
    assert gathered.std().item() == pytest.approx(math.sqrt(2) * spread, rel=0.1)
    assert offsets(0.0).std() > 0.3  # uniform over the image: a side's std of a difference is ~0.43
    half = (offsets(0.5).abs().amax((1, 2)) < 4 * spread).float().mean().item()
    assert 0.4 < half < 0.6
