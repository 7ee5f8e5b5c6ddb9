"""From images (or raw network outputs) to per-image ``Detections`` with 6D pose hypothesis pools.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera; images (B, 3, H, W) RGB in [0, 1];
K (B, 3, 3) or (3, 3) of the original W x H images. The network sees each image resized to S x S
(``ssd6d.data.network_input``, the resize of its training samples: non-uniform, with K scaled the same
way), so boxes are decoded in
S x S pixels, scaled back to W x H, and turned into translations with the original K.

Two steps, two classes (the pipeline's third, ``ssd6d.PoseDetector``, refines and verifies the pools into one
pose per detection):

- ``OutputDecoder``: raw network outputs -> detections, each with its pool of pose hypotheses. It holds
  everything but the network (priors, per-class reference tables, view masks, thresholds), so it also
  decodes outputs that did not come from a network (the oracle tests).
- ``HypothesisDetector``: images -> the same, running an ``SSD6D`` on them and its ``OutputDecoder`` on the
  outputs (tiles too).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch
from torch import Tensor

from ssd6d.data.bop import ObjectModel
from ssd6d.data.network_input import resize_to_network_input
from ssd6d.geometry.boxes import DEFAULT_VARIANCES
from ssd6d.geometry.camera import check_intrinsics
from ssd6d.geometry.symmetry import symmetric_view_mask, symmetry_rotations
from ssd6d.infer.config import DecoderConfig
from ssd6d.infer.decode import BoxDetections, class_thresholds, decode_detections
from ssd6d.infer.detections import Detections
from ssd6d.infer.pool import hypothesis_pool
from ssd6d.infer.reference_table import ReferenceTable
from ssd6d.infer.tiles import merge_tiles, premerge, tile_intrinsics, tile_windows
from ssd6d.model.box_pose import BoxPose, apply_box_deltas, box_sizes, crop_offsets
from ssd6d.model.ssd6d import SSD6D

OUTPUT_KEYS = ("cls_logits", "box_offsets")
SSD_POSE_KEYS = ("view_logits", "inplane_logits")  # needed where the views come from the SSD heads


def object_view_mask(model: ObjectModel, views: Tensor) -> Tensor:
    """(V,) bool: the views a symmetric object's canonical poses can take (all views for an asymmetric one)."""
    rotations = symmetry_rotations(model.symmetries_discrete, model.symmetries_continuous)
    return symmetric_view_mask(views.double(), rotations)


class OutputDecoder:
    """Raw SSD-6D outputs -> ``Detections`` per image: boxes, scores and a pool of pose hypotheses each.

    Args:
        priors: (A, 4) default boxes, xyxy pixels of the S x S network input.
        input_size: S.
        obj_ids: dataset object id of each foreground class (class c <-> logit c + 1).
        tables: one ``ReferenceTable`` per class, all with the same views, in-plane angles and z_ref.
        view_masks: (C, V) bool views each class can take (default: all).
        config: the thresholds, NMS, pool size and box fit (``DecoderConfig``; its z_ref and cache_dir are
            the tables' business, see ``from_models``).
    """

    def __init__(
        self,
        priors: Tensor,
        input_size: int,
        obj_ids: Sequence[int],
        tables: Sequence[ReferenceTable],
        view_masks: Tensor | None = None,
        config: DecoderConfig = DecoderConfig(),
        variances: tuple[float, float] = DEFAULT_VARIANCES,
    ):
        if len(tables) != len(obj_ids) or not obj_ids:
            raise ValueError(f"need one reference table per object id, got {len(tables)} for {list(obj_ids)}")
        first = tables[0]
        for obj_id, table in zip(obj_ids, tables):
            if not (
                torch.equal(table.views, first.views)
                and torch.equal(table.inplanes, first.inplanes)
                and table.z_ref == first.z_ref
            ):
                raise ValueError(
                    f"reference table of object {obj_id} has another view/in-plane/z_ref configuration"
                )
        V = len(first.views)
        if view_masks is None:
            view_masks = torch.ones(len(obj_ids), V, dtype=torch.bool)
        if view_masks.shape != (len(obj_ids), V) or view_masks.dtype != torch.bool:
            raise ValueError(
                f"view_masks must be ({len(obj_ids)}, {V}) bool, got {tuple(view_masks.shape)} {view_masks.dtype}"
            )
        self.priors, self.input_size, self.tables = priors, int(input_size), list(tables)
        self.obj_ids = torch.tensor(list(obj_ids), dtype=torch.long)
        self.views, self.inplanes, self.z_ref = first.views, first.inplanes, first.z_ref
        self.rotations = first.rotations.float()
        self.diag = torch.stack([t.diag for t in tables]).float()  # (C, V, R)
        self.centre_offset = torch.stack([t.centre_offset for t in tables]).float()  # (C, V, R, 2)
        self.view_masks = view_masks
        # hull vertices of every class padded to one length by repeating the first (boxes are unchanged)
        hulls = [t.hull_vertices.float() for t in tables]
        longest = max(len(h) for h in hulls)
        self.points = torch.stack([torch.cat([h, h[:1].expand(longest - len(h), 3)]) for h in hulls])
        self.config, self.variances = config, variances
        self.score_threshold = class_thresholds(config.score_threshold, len(obj_ids))  # (C,)

    @classmethod
    def from_models(
        cls,
        priors: Tensor,
        input_size: int,
        obj_ids: Sequence[int],
        models: Mapping[int, ObjectModel],
        views: Tensor,
        inplanes: Tensor,
        config: DecoderConfig = DecoderConfig(),
    ) -> OutputDecoder:
        """Reference tables (rendered at ``config.z_ref``, cached in ``config.cache_dir``) and symmetry view
        masks built from the object models."""
        missing = [i for i in obj_ids if i not in models]
        if missing:
            raise ValueError(f"no object model for object ids {missing} (have {sorted(models)})")
        tables = [
            ReferenceTable.build(models[i].mesh.vertices, views, inplanes, config.z_ref, config.cache_dir)
            for i in obj_ids
        ]
        masks = torch.stack([object_view_mask(models[i], views) for i in obj_ids])
        return cls(priors, input_size, obj_ids, tables, view_masks=masks, config=config)

    @property
    def pool_size(self) -> int:
        return min(self.config.top_views, len(self.views)) * min(self.config.top_inplanes, len(self.inplanes))

    def decode(
        self, outputs: Mapping[str, Tensor], K: Tensor, image_size: tuple[int, int],
        pose_logits: Callable[[BoxDetections], BoxPose] | None = None,
        keep: Callable[[BoxDetections], Tensor] | None = None,
    ) -> list[Detections]:
        """Detections of a batch from network outputs (``SSD6D.forward``'s dict, (B, A, ...)).

        K: (B, 3, 3) or (3, 3) intrinsics of the original images; image_size: their (W, H).
        pose_logits: the kept boxes (``BoxDetections``, network-input pixels) -> their view (N, V) and
        in-plane (N, R) logits (a box pose head's ``BoxPose``; with ``box_deltas`` the boxes are corrected by
        them before the translation is taken from them); None = the SSD heads' at each box's default box.
        keep: the decoded boxes -> the indices (ascending) of those to pose (e.g. ``tiles.premerge``; None: all).
        """
        expected = OUTPUT_KEYS + (SSD_POSE_KEYS if pose_logits is None else ())
        missing = [key for key in expected if key not in outputs]
        if missing:
            raise ValueError(f"network outputs lack {missing} (expected keys {list(expected)}; the SSD "
                             "heads' views are needed without a box pose head)")
        B = len(outputs["cls_logits"])
        K = check_intrinsics(K).float()
        if len(K) not in (1, B):
            raise ValueError(f"K has batch size {len(K)}, expected 1 or {B}")
        K = K.expand(B, 3, 3)
        kept = decode_detections(
            outputs["cls_logits"],
            outputs["box_offsets"],
            self.priors,
            self.score_threshold,
            self.config.nms_iou,
            self.config.top_k,
            self.config.pre_nms_top_k,
            self.variances,
            self.config.max_per_class,
        )
        if keep is not None:
            chosen = keep(kept)
            kept = BoxDetections(*(t[chosen] for t in kept))
        if pose_logits is None:
            view_logits = outputs["view_logits"][kept.image_idx, kept.prior_idx]
            inplane_logits = outputs["inplane_logits"][kept.image_idx, kept.prior_idx]
        else:
            offsets = crop_offsets(self.config.box_crops)
            for round_ in range(self.config.box_rounds):
                views, inplanes, corrected = averaged_box_pose(pose_logits, kept, offsets)
                if round_ == 0:  # the views of the crop the head was trained on: a detector's box, jittered
                    view_logits, inplane_logits = views, inplanes
                if corrected is None:
                    break
                # clipped to the input, as the training boxes were; a box corrected to nothing (at the input's
                # border, or a head's wild guess) stays as it was
                corrected = corrected.clamp(0, self.input_size)
                valid = (corrected[:, 2:] - corrected[:, :2] >= 1).all(dim=1, keepdim=True)
                kept = kept._replace(boxes=torch.where(valid, corrected, kept.boxes))
        width, height = image_size
        scale = kept.boxes.new_tensor([width, height, width, height]) / self.input_size
        boxes = kept.boxes * scale
        pool = hypothesis_pool(
            boxes,
            K[kept.image_idx].to(boxes),
            kept.labels,
            view_logits,
            inplane_logits,
            self.rotations,
            self.diag,
            self.centre_offset,
            self.view_masks.to(boxes.device),
            self.points,
            self.config.box_fit_iterations,
            self.config.top_views,
            self.config.top_inplanes,
            self.z_ref,
            self.config.off_axis,
            image_size,
        )
        best = pool.scores.argmax(dim=1)
        obj_ids = self.obj_ids.to(boxes.device)[kept.labels]
        counts = torch.bincount(kept.image_idx, minlength=B).tolist()  # kept is sorted by image
        parts = [t.split(counts) for t in (boxes, obj_ids, kept.scores, pool.R, pool.t, pool.scores, best)]
        return [Detections(*fields) for fields in zip(*parts)]


def averaged_box_pose(pose_logits: Callable[[BoxDetections], BoxPose], kept: BoxDetections,
                      offsets: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
    """A box pose head's outputs for ``kept``, averaged over crops of each box moved by ``offsets`` (n, 4)
    (``crop_offsets``; one batch): view (N, V) and in-plane log-probabilities (the mean of each crop's), and
    the corrected boxes (N, 4) (the mean of each crop's correction; None without ``box_deltas``)."""
    n, N = len(offsets), len(kept.boxes)
    boxes = (kept.boxes + offsets[:, None].to(kept.boxes) * box_sizes(kept.boxes)).flatten(0, 1)
    pose = pose_logits(BoxDetections(*(t.repeat(n) for t in kept[:4]), boxes))
    views = pose.view_logits.log_softmax(-1).unflatten(0, (n, N)).mean(0)
    inplanes = pose.inplane_logits.log_softmax(-1).unflatten(0, (n, N)).mean(0)
    if pose.box_deltas is None:
        return views, inplanes, None
    return views, inplanes, apply_box_deltas(boxes, pose.box_deltas).unflatten(0, (n, N)).mean(0)


class HypothesisDetector:
    """Images -> ``Detections`` with pose hypothesis pools, unrefined: an ``SSD6D`` network plus its
    ``OutputDecoder``.

    Args:
        model: the network; its classes, views and in-plane bins must match obj_ids, views, inplanes.
        obj_ids, models, views, inplanes: the classes' object ids and models, the (view, in-plane) configuration.
        config: the decoding settings (``DecoderConfig``, conf/infer/).
        K_default: (3, 3) intrinsics used when ``detect`` gets none (they must belong to the images' size).
        image_size: network input S (default: the backbone's).
        tiles: n > 1 detects on an n x n grid of overlapping tiles of each image (``ssd6d.infer.tiles``), for a
            network trained on such tiles of the camera (its checkpoint's meta ``tiles``); 1 = whole images.
    """

    def __init__(
        self,
        model: SSD6D,
        obj_ids: Sequence[int],
        models: Mapping[int, ObjectModel],
        views: Tensor,
        inplanes: Tensor,
        config: DecoderConfig = DecoderConfig(),
        K_default: Tensor | None = None,
        image_size: int | None = None,
        tiles: int = 1,
    ):
        if tiles < 1:
            raise ValueError(f"need tiles >= 1, got {tiles}")
        counts = (len(obj_ids), len(views), len(inplanes))
        if counts != (model.num_classes, model.num_views, model.num_inplanes):
            raise ValueError(
                f"model predicts (classes, views, in-planes) = {(model.num_classes, model.num_views, model.num_inplanes)},"
                f" but got {counts} object ids, views and in-plane angles"
            )
        self.model, self.tiles = model.eval(), int(tiles)
        self.image_size = int(image_size or model.default_image_size)
        self.K_default = (
            None if K_default is None else check_intrinsics(torch.as_tensor(K_default, dtype=torch.float32))
        )
        self.decoder = OutputDecoder.from_models(
            model.priors(self.image_size),
            self.image_size,
            obj_ids,
            models,
            views,
            inplanes,
            config,
        )

    @torch.no_grad()
    def detect(self, images: Tensor, K: Tensor | None = None) -> list[Detections]:
        """Detections of images (B, 3, H, W) in [0, 1] with intrinsics K (B, 3, 3) or (3, 3) (default K_default):
        of the whole images, or of their ``tiles`` x ``tiles`` tiles, merged (``ssd6d.infer.tiles``)."""
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images must have shape (B, 3, H, W), got {tuple(images.shape)}")
        if K is None:
            if self.K_default is None:
                raise ValueError("detect needs K: no intrinsics given and the HypothesisDetector has no K_default")
            K = self.K_default
        height, width = images.shape[-2:]
        device = next(self.model.parameters()).device
        images, K = images.to(device), K.to(device)
        n = self.tiles
        if n == 1:
            return self.decode(self.network_input(images), K, (width, height))
        K = check_intrinsics(K.float())
        if len(K) not in (1, len(images)):
            raise ValueError(f"K has batch size {len(K)}, expected 1 or {len(images)}")
        K = K.expand(len(images), 3, 3)
        windows = tile_windows(width, height, n)  # (T, 4)
        (x0, y0, x1, y1), T = windows[0].tolist(), len(windows)  # all tiles have the first one's size
        crops = torch.stack([images[..., b:b + y1 - y0, a:a + x1 - x0] for a, b in windows[:, :2].tolist()], 1)
        config = self.decoder.config

        def premerged(kept: BoxDetections) -> Tensor:  # poses only for the boxes that can survive the merge
            return premerge(kept, T, config.max_per_class)

        tiles = self.decode(self.network_input(crops.flatten(0, 1)), tile_intrinsics(K, windows).flatten(0, 1),
                            (x1 - x0, y1 - y0), premerged)
        return [merge_tiles(tiles[i * T:(i + 1) * T], windows, (width, height), config.nms_iou, config.top_k,
                            config.max_per_class) for i in range(len(images))]

    def decode(self, network_input: Tensor, K: Tensor, image_size: tuple[int, int],
               keep: Callable[[BoxDetections], Tensor] | None = None) -> list[Detections]:
        """The network on its input (B, 3, S, S), decoded (the boxes ``keep`` picks, ``OutputDecoder.decode``);
        the pool's views from the box pose head where the network has one."""
        outputs = self.model(network_input)
        pose_logits = None
        if getattr(self.model, "box_pose", None) is not None:
            def pose_logits(kept: BoxDetections) -> BoxPose:
                return self.model.box_pose_logits(network_input, outputs, kept.image_idx, kept.boxes, kept.labels)
        return self.decoder.decode(outputs, K, image_size, pose_logits, keep)

    def network_input(self, images: Tensor) -> Tensor:
        """Images (B, 3, H, W) resized to the network's S x S, as training resized its samples."""
        return resize_to_network_input(images, self.image_size)
