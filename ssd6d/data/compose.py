"""Training scenes composed on the fly from the per-view render bank: no rendering in the training loop.

Conventions as in ``ssd6d``: metres, ``x_cam = R @ x_model + t``, OpenCV camera, boxes ``xyxy`` pixels,
images ``(B, 3, S, S)`` float RGB in [0, 1].

Each instance of a batch draws an object, a bank view, a lighting, an in-plane angle ``a`` (uniform over
the binned range), a depth ``z`` (uniform in ``distance_range``) and an image position (uniform, with
``border_margin`` around the image; in a share ``cluster_p`` of the images, the objects gathered around
one point, so that they hide each other as on a tabletop), which fix ``t``. Its bank crop is warped by the homography

    H = K · R_ray(t) · R_z(a) · diag(s, s, 1) · K_crop^-1,   s = d_bank / |t|

(``ssd6d.render.view_bank``): the image of the pose ``R = R_ray(t) R_z(a) R(view)`` at ``t``, exact but
for the distance scale. The instances are laid over a background front to back by distance (alpha
compositing: each pixel shows the nearest layer covering it), so they occlude each other. Visible masks
and visible fractions come from the warped silhouettes; instances below ``min_visib_fract`` or
``min_visib_pixels`` are taken out of the picture, as ``ssd6d.data.synthetic_scenes`` does. Each instance's box is
the tight box of its whole warped silhouette, before occlusion and clipped to the image (``box="whole"``,
like BOP's ``bbox_obj`` of a render: the box the box -> translation step assumes), or of its visible part
(``box="visible"``, ``bbox_visib``). Labels are those of the
pose relative to its viewing ray (``PoseLabeler``), i.e. of ``R_z(a) R(view)``: what the picture shows.

Domain randomization (we train on renders and test on real photos, ``ssd6d.data.textures``): the background
is a crop of a photo or, for a fraction ``procedural_background_p`` of the images, a procedural texture,
either with a random colour shift; up to ``max_distractors`` random shapes filled with such backgrounds are
layers of the same compositing at random depths in ``distance_range``, so they occlude objects and objects
occlude them; a share ``cutout_p`` of them are cut-outs instead (``ssd6d.data.cutouts``: pictures of other
things with a transparent surround, turned, scaled and tinted), so that things which look like objects but are
none of them are negatives too. Distractors carry no label; the objects' visibility accounts for them.

All randomness comes from the ``torch.Generator`` given to ``compose``: the same generator state gives the
same batch, on any device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from kornia.geometry.transform import crop_and_resize, warp_affine, warp_perspective
from torch import Tensor

from ssd6d.data.dataset import PoseLabeler, check_box_kind
from ssd6d.data.synthetic_scenes import check_clustering, check_counts_and_distances
from ssd6d.data.textures import procedural_textures, random_shape_alphas
from ssd6d.geometry.boxes import boxes_of_masks
from ssd6d.geometry.rotation import inplane_rotation, ray_rotation
from ssd6d.render.view_bank import ViewBank


@dataclass(frozen=True)
class CompositionConfig:
    """What a composed scene looks like; angles in degrees, distances in metres, sizes in network pixels."""

    image_size: int
    min_objects: int = 1
    max_objects: int = 4
    distance_range: tuple[float, float] = (0.35, 1.5)
    border_margin: float = 0.05
    inplane_min_deg: float = -45.0
    inplane_max_deg: float = 45.0
    min_visib_fract: float = 0.3
    min_visib_pixels: int = 50
    background_crop: tuple[float, float] = (0.3, 1.0)  # side of the background crop, fraction of the photo
    # each instance's colours times a random gain in [1 - j, 1 + j] (and a tint of a third of that per
    # channel): the light on an object varies independently of the background's
    instance_gain_jitter: float = 0.3
    # each background's gain and contrast (about its mean) in [1 - j, 1 + j], a tint of a third of that
    background_color_jitter: float = 0.3
    procedural_background_p: float = 0.3  # images (and distractor fills) with a procedural texture, no photo
    max_distractors: int = 3  # unlabelled occluders per image, uniform in 0..max_distractors
    distractor_size: tuple[float, float] = (0.1, 0.4)  # diameter of a distractor's circumcircle / image side
    # a share of the distractors that are cut-outs (``ssd6d.data.cutouts``: pictures of other things, their
    # square's side in distractor_size) instead of random shapes; needs the composer's ``cutouts``
    cutout_p: float = 0.0
    box: str = "whole"  # each instance's box: of its whole silhouette ("whole") or of its visible part ("visible")
    # a share of the images (cluster_p) place their objects around one random point, each off it by a normal
    # of cluster_spread of the image side per axis: objects hide each other, as on LM-O's tabletop (as
    # ssd6d.data.synthetic_scenes.SceneConfig's)
    cluster_p: float = 0.0
    cluster_spread: float = 0.12

    def __post_init__(self):
        check_counts_and_distances(self.min_objects, self.max_objects, self.distance_range)
        check_box_kind(self.box)
        for name in ("instance_gain_jitter", "background_color_jitter"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        check_clustering(self.cluster_p, self.cluster_spread)
        if not 0 <= self.procedural_background_p <= 1:
            raise ValueError(f"procedural_background_p must be in [0, 1], got {self.procedural_background_p}")
        if not 0 <= self.cutout_p <= 1:
            raise ValueError(f"cutout_p must be in [0, 1], got {self.cutout_p}")
        if self.max_distractors < 0:
            raise ValueError(f"max_distractors must be >= 0, got {self.max_distractors}")
        if not 0 < self.distractor_size[0] <= self.distractor_size[1]:
            raise ValueError(f"distractor_size must be (min, max) with 0 < min <= max, got {self.distractor_size}")
        if self.image_size < 8:
            raise ValueError(f"image_size must be >= 8 pixels, got {self.image_size}")


def bank_pyramid(bank: ViewBank, min_size: int = 16) -> list[tuple[Tensor, Tensor]]:
    """The bank's crops and 2x box-filtered reductions down to ``min_size`` pixels: [(rgb uint8 (O, V, L, D,
    3, c_k, c_k), alpha float16 (O, V, D, c_k, c_k) coverage)], level 0 the bank itself. The RGB of the
    bank is rendered over black, i.e. premultiplied by the coverage, so both average alike."""
    rgb, alpha = bank.rgb, bank.alpha.to(torch.float16)
    levels = [(rgb, alpha)]
    while rgb.shape[-1] // 2 >= min_size:
        c = rgb.shape[-1] // 2 * 2  # an odd side loses its last row and column
        rgb = torch.nn.functional.avg_pool2d(rgb[..., :c, :c].flatten(0, -4).float(), 2).round()
        rgb = rgb.to(torch.uint8).reshape(*bank.rgb.shape[:-2], c // 2, c // 2)
        alpha = torch.nn.functional.avg_pool2d(alpha[..., :c, :c].flatten(0, -3)[:, None].float(), 2)
        alpha = alpha.to(torch.float16).reshape(*bank.alpha.shape[:-2], c // 2, c // 2)
        levels.append((rgb, alpha))
    return levels


def level_to_crop_pixels(level: int) -> Tensor:
    """(3, 3) float64 map from pixels of pyramid ``level`` to the bank crop's pixels (centres at integers:
    a level-k pixel x covers crop pixels 2^k x .. 2^k x + 2^k - 1)."""
    f = 2.0**level
    return torch.tensor([[f, 0.0, (f - 1) / 2], [0.0, f, (f - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)


def homography_area_scale(H: Tensor, points: Tensor) -> Tensor:
    """|det| of the Jacobian of the homographies H (N, 3, 3) at source pixels ``points`` (N, 2): the factor
    by which a small area there grows. For x' = (H p)_xy / (H p)_z it is det(H) / (h_3 . p)^3."""
    p = torch.cat([points, torch.ones_like(points[:, :1])], -1)
    w = (H[:, 2] * p).sum(-1)
    return (torch.linalg.det(H) / w**3).abs()


class SceneComposer:
    """Composes batches of training scenes (module docstring).

    Args:
        bank: the objects' view bank (``ssd6d.render.view_bank``); its objects must be the labeler's.
        labeler: ray-relative (view, in-plane) labels of the configured sphere and bins.
        backgrounds: (P, 3, h, w) uint8 photos (``ssd6d.data.backgrounds.background_tensor``).
        K: (3, 3) intrinsics of the S x S network image.
        config: ``CompositionConfig``.
        device: where the images are composed (the training device).
        cutouts: (N, 4, c, c) uint8 cut-outs (``ssd6d.data.cutouts.load_cutouts``), for ``config.cutout_p``.
    """

    def __init__(self, bank: ViewBank, labeler: PoseLabeler, backgrounds: Tensor, K: Tensor,
                 config: CompositionConfig, device: torch.device | str = "cpu", cutouts: Tensor | None = None):
        if list(bank.obj_ids) != list(labeler.obj_ids):
            raise ValueError(f"the view bank holds objects {list(bank.obj_ids)}, the labeler {labeler.obj_ids}")
        if backgrounds.ndim != 4 or backgrounds.shape[1] != 3 or backgrounds.dtype != torch.uint8:
            raise ValueError(f"backgrounds must be (P, 3, h, w) uint8, got {tuple(backgrounds.shape)} "
                             f"{backgrounds.dtype}")
        self.device = torch.device(device)
        self.bank, self.labeler, self.config = bank, labeler, config
        self.levels = [(rgb.to(self.device), alpha.to(self.device)) for rgb, alpha in bank_pyramid(bank)]
        self.K = torch.as_tensor(K, dtype=torch.float64).reshape(3, 3)
        self.K_crop_inv = torch.linalg.inv(bank.K)  # (O, D, 3, 3)
        self.view_rotations = bank.rotations()  # (V, 3, 3)
        self.area = bank.area  # (O, V, D)
        self.backgrounds = backgrounds.to(self.device)
        if config.cutout_p > 0 and (cutouts is None or cutouts.ndim != 4 or cutouts.shape[1] != 4):
            raise ValueError(f"cutout_p {config.cutout_p} needs cutouts (N, 4, c, c), got "
                             f"{None if cutouts is None else tuple(cutouts.shape)}")
        # the cut-outs and their 2x reduction: each is warped from the level nearest its size in the image
        self.cutout_levels = [] if cutouts is None else [cutouts.to(self.device).float() / 255]
        if self.cutout_levels:
            self.cutout_levels.append(torch.nn.functional.avg_pool2d(self.cutout_levels[0], 2))

    def sample_poses(self, generator: torch.Generator, n: int, group: int = 1) -> dict[str, Tensor]:
        """``n`` random instances (module docstring), as ``place`` returns them; each run of ``group``
        instances (one image's) is clustered with probability ``cluster_p`` (``CompositionConfig``)."""
        cfg, bank = self.config, self.bank
        O, V, L = bank.rgb.shape[:3]

        def uniform(lo, hi):
            return lo + (hi - lo) * torch.rand(n, generator=generator, dtype=torch.float64)

        obj = torch.randint(O, (n,), generator=generator)
        view = torch.randint(V, (n,), generator=generator)
        light = torch.randint(L, (n,), generator=generator)
        inplane = torch.deg2rad(uniform(cfg.inplane_min_deg, cfg.inplane_max_deg))
        z = uniform(*cfg.distance_range)
        S, m = cfg.image_size, cfg.border_margin
        pixels = torch.stack([uniform(-m * S, (1 + m) * S), uniform(-m * S, (1 + m) * S),
                              torch.ones(n, dtype=torch.float64)], -1)
        if cfg.cluster_p > 0:  # no draw when off: the batches of before stay as they were
            images = -(-n // group)
            clustered = (torch.rand(images, generator=generator) < cfg.cluster_p).repeat_interleave(group)[:n]
            centre = pixels[::group, :2].repeat_interleave(group, 0)[:n]  # the image's first position
            spread = cfg.cluster_spread * S * torch.randn(n, 2, generator=generator, dtype=torch.float64)
            near = (centre + spread).clamp(-m * S, (1 + m) * S)
            pixels[:, :2] = torch.where(clustered[:, None], near, pixels[:, :2])
        t = (pixels @ torch.linalg.inv(self.K).T) * z[:, None]  # rays with unit z, times the depth
        return self.place(obj, view, light, inplane, t)

    def place(self, obj: Tensor, view: Tensor, light: Tensor, inplane: Tensor, t: Tensor) -> dict[str, Tensor]:
        """Instances (CPU) of bank objects ``obj`` (n,) at bank views ``view`` (n,) under lightings ``light``
        (n,), turned by ``inplane`` (n,) radians and placed at ``t`` (n, 3) metres: adds the nearest bank
        distance ``dist_idx``, the ``distance`` |t|, the pose ``R`` (n, 3, 3), the homography ``H``
        (n, 3, 3) from the bank crop to the image and its ``area_scale`` (n,) at the crop centre."""
        distances = self.bank.distances
        distance = t.norm(dim=-1)
        dist_idx = (distances[None].log() - distance[:, None].log()).abs().argmin(dim=1)
        scale = distances[dist_idx] / distance
        turn = ray_rotation(t) @ inplane_rotation(inplane)  # in-plane turn, then the camera turn onto the ray
        R = turn @ self.view_rotations[view]
        shrink = torch.diag_embed(torch.stack([scale, scale, torch.ones_like(scale)], -1))
        H = self.K @ turn @ shrink @ self.K_crop_inv[obj, dist_idx]
        area_scale = homography_area_scale(H, self.bank.K[obj, dist_idx, :2, 2])  # at the crop centre
        return {"obj": obj, "view": view, "light": light, "dist_idx": dist_idx, "distance": distance, "R": R,
                "t": t, "H": H, "area_scale": area_scale}

    def warp(self, pose: dict[str, Tensor], index: Tensor) -> Tensor:
        """The instances ``index`` of ``pose`` warped into the S x S image: (N, 4, S, S) premultiplied RGB and
        alpha in [0, 1], on the device. Each instance samples the finest pyramid level (``bank_pyramid``) it
        shrinks by at most 2x, so a crop shrunk several times is not aliased."""
        H = pose["H"][index]
        magnification = pose["area_scale"][index].sqrt()
        # the finest level shrunk at most 2x: as sharp as a render at the image's own resolution
        level = (-magnification.log2()).floor().clamp(0, len(self.levels) - 1).long()
        S = self.config.image_size
        out = torch.zeros(len(index), 4, S, S, device=self.device)
        for k in level.unique().tolist():
            rows = (level == k).nonzero()[:, 0]
            rgb, alpha = self.levels[k]
            obj, view, light, dist_idx = (pose[key][index[rows]].to(self.device)
                                          for key in ("obj", "view", "light", "dist_idx"))
            src = torch.cat([rgb[obj, view, light, dist_idx].float() / 255, alpha[obj, view, dist_idx][:, None].float()], 1)
            out[rows.to(self.device)] = warp_perspective(src, (H[rows] @ level_to_crop_pixels(k)).float().to(self.device),
                                                         (S, S), align_corners=True)
        return out

    def photo_crops(self, generator: torch.Generator, n: int) -> Tensor:
        """(n, 3, S, S) float random square crops of random photos, resized to S."""
        P, _, h, w = self.backgrounds.shape
        index = torch.randint(P, (n,), generator=generator)
        lo, hi = self.config.background_crop
        side = (lo + (hi - lo) * torch.rand(n, generator=generator)) * min(h, w)
        x0 = torch.rand(n, generator=generator) * (w - side)
        y0 = torch.rand(n, generator=generator) * (h - side)
        x1, y1 = x0 + side - 1, y0 + side - 1
        corners = torch.stack([torch.stack([x0, y0], -1), torch.stack([x1, y0], -1), torch.stack([x1, y1], -1),
                               torch.stack([x0, y1], -1)], 1).to(self.device)
        S = self.config.image_size
        if n == 0:
            return torch.zeros(0, 3, S, S, device=self.device)
        photos = self.backgrounds[index.to(self.device)].float()  # scaled to [0, 1] once cropped: fewer pixels
        return (crop_and_resize(photos, corners, (S, S), align_corners=True) / 255).clamp(0, 1)

    def backgrounds_batch(self, generator: torch.Generator, batch_size: int) -> Tensor:
        """(B, 3, S, S) float backgrounds: photo crops (``photo_crops``) or, each with probability
        ``procedural_background_p``, procedural textures; then a random gain, contrast and tint each."""
        cfg, S, B = self.config, self.config.image_size, batch_size
        if cfg.procedural_background_p == 0:  # no draw: randomization off gives the batches of before it
            images = self.photo_crops(generator, B)
        else:
            procedural = torch.rand(B, generator=generator) < cfg.procedural_background_p
            images = torch.empty(B, 3, S, S, device=self.device)
            images[(~procedural).to(self.device)] = self.photo_crops(generator, int((~procedural).sum()))
            images[procedural.to(self.device)] = procedural_textures(generator, int(procedural.sum()), S,
                                                                     self.device)
        j = cfg.background_color_jitter
        if j > 0:  # real photos are shot under other light and white balance than the background photos
            gain, contrast = (1 + j * (2 * torch.rand(2, B, 1, 1, 1, generator=generator) - 1)).to(self.device)
            tint = (1 + j / 3 * (2 * torch.rand(B, 3, 1, 1, generator=generator) - 1)).to(self.device)
            mean = images.mean((1, 2, 3), keepdim=True)
            images = (((images - mean) * contrast + mean) * gain * tint).clamp(0, 1)
        return images

    def sample_distractors(self, generator: torch.Generator, batch_size: int) -> Tensor:
        """(B, D) float64 distances (metres, uniform in ``distance_range`` like the objects') of each image's
        0..``max_distractors`` distractors, inf for the slots not in use. D = 0 draws nothing."""
        cfg, B, D = self.config, batch_size, self.config.max_distractors
        if D == 0:
            return torch.zeros(B, 0, dtype=torch.float64)
        counts = torch.randint(D + 1, (B,), generator=generator)
        lo, hi = cfg.distance_range
        distance = lo + (hi - lo) * torch.rand(B, D, generator=generator, dtype=torch.float64)
        return distance.masked_fill(torch.arange(D) >= counts[:, None], math.inf)

    def distractors(self, generator: torch.Generator, n: int) -> Tensor:
        """(n, 4, S, S) random shapes (``ssd6d.data.textures.random_shape_alphas``) filled with backgrounds
        (``backgrounds_batch``): premultiplied RGB and alpha, as ``warp`` gives the objects."""
        S = self.config.image_size
        alpha = random_shape_alphas(generator, n, S, self.config.distractor_size, self.device)
        layers = torch.cat([self.backgrounds_batch(generator, n) * alpha, alpha], 1)
        if self.config.cutout_p > 0:  # no draw when off: the batches of before stay as they were
            pasted = torch.rand(n, generator=generator) < self.config.cutout_p
            layers[pasted.to(self.device)] = self.pasted_cutouts(generator, int(pasted.sum()))
        return layers

    def pasted_cutouts(self, generator: torch.Generator, n: int) -> Tensor:
        """(n, 4, S, S) random cut-outs (premultiplied RGB and alpha): each turned by a random angle, its
        square's side a random fraction in ``distractor_size`` of the image side, centred anywhere, and its
        colours times a gain as the objects' (``instance_gain_jitter``)."""
        cfg, S = self.config, self.config.image_size
        index = torch.randint(len(self.cutout_levels[0]), (n,), generator=generator)
        side = cfg.distractor_size[0] + (cfg.distractor_size[1] - cfg.distractor_size[0]) * torch.rand(
            n, generator=generator)
        side = side * S
        angle = 2 * math.pi * torch.rand(n, generator=generator)
        centre = (S - 1) * torch.rand(n, 2, generator=generator)
        j = cfg.instance_gain_jitter
        gain = (1 + j * (2 * torch.rand(n, 1, generator=generator) - 1)) \
            * (1 + j / 3 * (2 * torch.rand(n, 3, generator=generator) - 1))
        out = torch.zeros(n, 4, S, S, device=self.device)
        level = (side < self.cutout_levels[0].shape[-1] / 2).long()  # shrink at most 2x from a level
        for k, cutouts in enumerate(self.cutout_levels):
            rows = (level == k).nonzero()[:, 0]
            if not len(rows):
                continue
            c = cutouts.shape[-1]
            scale = side[rows] / c
            cos, sin = scale * angle[rows].cos(), scale * angle[rows].sin()
            half = (c - 1) / 2  # the square's centre goes to the centre drawn
            shift = centre[rows] - half * torch.stack([cos - sin, sin + cos], -1)
            M = torch.stack([torch.stack([cos, -sin, shift[:, 0]], -1), torch.stack([sin, cos, shift[:, 1]], -1)], 1)
            warped = warp_affine(cutouts[index[rows].to(self.device)], M.to(self.device), (S, S), align_corners=True)
            warped[:, :3] *= gain[rows, :, None, None].to(warped)
            out[rows.to(self.device)] = warped
        return out.clamp(0, 1)

    def compose(self, generator: torch.Generator, batch_size: int) -> tuple[Tensor, list[dict]]:
        """A batch: images (B, 3, S, S) on the device and one ground-truth dict per image (the keys of
        ``ssd6d.data.dataset`` samples, on the CPU: boxes, labels, views, inplanes, obj_ids, R, t, K, ...)."""
        cfg, S = self.config, self.config.image_size
        B, M = batch_size, cfg.max_objects
        counts = torch.randint(cfg.min_objects, cfg.max_objects + 1, (B,), generator=generator)
        pose = self.sample_poses(generator, B * M, group=M)
        background = self.backgrounds_batch(generator, B)
        distractor_distance = self.sample_distractors(generator, B)  # (B, D)

        # the layers of each image nearest first: slots 0..M-1 objects, M.. distractors (those in use)
        distance = torch.cat([pose["distance"].reshape(B, M).masked_fill(torch.arange(M) >= counts[:, None],
                                                                         math.inf), distractor_distance], 1)
        layer_counts = counts + distractor_distance.isfinite().sum(1)
        T = int(layer_counts.max())  # layers needed (the rest are empty in every image)
        order = distance.argsort(dim=1)[:, :T]  # (B, T) slot of each layer
        in_use = torch.arange(T)[None] < layer_counts[:, None]  # (B, T)
        is_object = in_use & (order < M)
        is_distractor = in_use & (order >= M)
        flat = (order + torch.arange(B)[:, None] * M)[is_object]  # objects in use, image by image, nearest first
        warped = self.warp(pose, flat)
        j = cfg.instance_gain_jitter
        gain = (1 + j * (2 * torch.rand(len(flat), 1, generator=generator) - 1)) \
            * (1 + j / 3 * (2 * torch.rand(len(flat), 3, generator=generator) - 1))
        warped[:, :3] *= gain[:, :, None, None].to(warped)
        layers = warped.new_zeros(B, T, 4, S, S)
        layers[is_object.to(self.device)] = warped
        layers[is_distractor.to(self.device)] = self.distractors(generator, int(is_distractor.sum()))
        rgb, alpha = layers[:, :, :3], layers[:, :, 3].clamp(0, 1)  # rgb premultiplied by alpha

        full_area = torch.ones(B, T)  # objects' silhouette pixels in and beyond the image
        full_area[is_object] = (self.area[pose["obj"][flat], pose["view"][flat], pose["dist_idx"][flat]]
                                * pose["area_scale"][flat]).float()
        transparency, weight, visible, pixels = _front_to_back(alpha)
        fraction = (pixels / full_area).clamp(max=1.0) * is_object
        keep = is_object & (fraction >= cfg.min_visib_fract) & (pixels >= cfg.min_visib_pixels)
        if (keep != is_object).any():  # take the hardly visible ones out; uncovering only adds visibility
            kept = (keep | is_distractor).to(alpha.device)[:, :, None, None]
            alpha, rgb = alpha * kept, rgb * kept[:, :, None]
            transparency, weight, visible, pixels = _front_to_back(alpha)
            fraction = (pixels / full_area).clamp(max=1.0) * keep
        # premultiplied "over", front to back: each layer shows through the transparency of those in front
        images = (transparency[:, :, None] * rgb).sum(1) + (1 - weight.sum(1, keepdim=True)) * background
        position = torch.full((B, T), -1, dtype=torch.long)
        position[is_object] = torch.arange(len(flat))
        instance = flat[position[keep]]  # the kept instances, image by image, nearest first
        # a kept instance with no pixel over alpha 0.5 gets (0, 0, 0, 0): no area, so no default box matches it
        boxes = boxes_of_masks(alpha > 0.5 if cfg.box == "whole" else visible).cpu()[keep].nan_to_num(0.0)
        ground_truth = self._ground_truth(pose, instance, keep.nonzero()[:, 0], boxes, fraction[keep], B)
        return images.clamp(0, 1), ground_truth

    def _ground_truth(self, pose: dict, instance: Tensor, image_of: Tensor, boxes: Tensor, fraction: Tensor,
                      batch_size: int) -> list[dict]:
        """One ground-truth dict per image from the kept instances (indices into ``pose``)."""
        obj_ids = torch.tensor(self.bank.obj_ids, dtype=torch.long)[pose["obj"][instance]]
        R, t = pose["R"][instance], pose["t"][instance]
        views, inplanes = self.labeler(obj_ids.tolist(), R, t)
        labels = self.labeler.class_index(obj_ids.tolist())
        K = self.K.float()
        targets = []
        for b in range(batch_size):  # per image, as the dataset samples are
            rows = image_of == b
            targets.append({
                "boxes": boxes[rows], "labels": labels[rows], "views": views[rows], "inplanes": inplanes[rows],
                "obj_ids": obj_ids[rows], "R": R[rows].float(), "t": t[rows].float(),
                "visib_fract": fraction[rows], "K": K, "scene_id": 0, "im_id": b,
            })
        return targets


def _front_to_back(alpha: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Alpha compositing of layers (B, M, S, S) ordered nearest first: the transparency of the layers in
    front of each, each layer's weight in the picture (alpha times that), its visible mask (weight > 0.5)
    and its visible pixel count (B, M) on the CPU."""
    B, _, S, _ = alpha.shape
    transparency = torch.cumprod(torch.cat([alpha.new_ones(B, 1, S, S), 1 - alpha[:, :-1]], 1), 1)
    weight = alpha * transparency
    visible = weight > 0.5
    return transparency, weight, visible, visible.flatten(2).sum(-1).cpu().float()
