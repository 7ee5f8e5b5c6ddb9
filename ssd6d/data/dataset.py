"""Torch datasets of labelled detection samples, from a BOP folder or from freshly generated scenes.

Both serve the same sample, a dict with the image resized to ``S x S`` (the network's input; the
intrinsics are scaled the same way, so training renders and real images resized alike match):

    image     (3, S, S) float RGB in [0, 1]
    boxes     (M, 4) xyxy pixels in S x S pixels: of the whole object (BOP's ``bbox_obj`` clipped to the
              image; ``box="whole"``, the default) or of its visible part (``bbox_visib``; ``box="visible"``)
    labels    (M,) long class index 1..C (0 is background): position of obj_id in ``labeler.obj_ids`` + 1
    views     (M,) long, inplanes (M,) long: symmetry-aware nearest (view, in-plane) labels of the
              ray-relative pose ``R_ray(t)^T @ R`` (``PoseLabeler``)
    obj_ids   (M,) long; R (M, 3, 3); t (M, 3) metres; K (3, 3) scaled to S x S
    visib_fract (M,) float, the visible share of each silhouette (NaN where the dataset has none)
    scene_id, im_id: ints

Instances without visible pixels or below ``min_visib_fract`` are left out.

Labels are ray-relative: a convolutional head sees appearance, not image position, and an object at ``t``
looks like the on-axis object with the pose ``R_ray(t)^T @ R`` (``ssd6d.geometry.rotation``), so that pose
is labelled; inference applies the off-axis correction (``ssd6d.infer.pool``, ``off_axis=True``).
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, boxes xyxy pixels.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ssd6d.data.bop import GtInstance, ObjectModel, load_frames
from ssd6d.data.camera import scale_intrinsics
from ssd6d.data.network_input import resize_to_network_input
from ssd6d.data.synthetic_scenes import SceneGenerator
from ssd6d.geometry.rotation import nearest_rotation, ray_relative_rotation
from ssd6d.geometry.symmetry import assign_view_inplane, symmetric_view_mask, symmetry_rotations
from ssd6d.geometry.views import ViewConfig

BOX_KINDS = ("whole", "visible")


def check_box_kind(box: str) -> str:
    """``box`` if it names a kind of instance box (``BOX_KINDS``), else a ValueError."""
    if box not in BOX_KINDS:
        raise ValueError(f"box must be one of {BOX_KINDS} (the whole object's box or its visible part's), got {box!r}")
    return box


def instance_box(inst: GtInstance, box: str, width: int, height: int) -> np.ndarray | None:
    """The xyxy box of kind ``box`` of an instance in a ``width`` x ``height`` image: ``bbox_obj`` clipped to
    the image (BOP's extends beyond it), or ``bbox_visib``. None where the instance has none or it is empty."""
    b = inst.bbox_obj if box == "whole" else inst.bbox_visib
    if b is None or inst.bbox_visib is None or inst.bbox_visib[2] <= inst.bbox_visib[0]:
        return None  # nothing of it is seen
    b = np.clip(np.asarray(b, dtype=np.float64), 0, [width, height, width, height])
    return b if b[2] > b[0] and b[3] > b[1] else None


class PoseLabeler:
    """Symmetry-aware (view, in-plane) labels of poses, for one set of objects and one view configuration."""

    def __init__(
        self,
        models: dict[int, ObjectModel],
        views: ViewConfig = ViewConfig(),
    ):
        if not models:
            raise ValueError("PoseLabeler needs at least one object model")
        self.obj_ids = sorted(models)
        self.view_config = views
        self.views = views.views().double()
        self.inplanes = views.inplanes().double()
        self.sym_rotations = {obj_id: symmetry_rotations(m.symmetries_discrete, m.symmetries_continuous)
                              for obj_id, m in models.items()}

    @property
    def num_classes(self) -> int:
        return len(self.obj_ids)

    @property
    def num_views(self) -> int:
        return len(self.views)

    @property
    def num_inplanes(self) -> int:
        return len(self.inplanes)

    def class_index(self, obj_ids) -> torch.Tensor:
        """Class indices (M,) long in 1..C of object ids (M,); an unknown id raises."""
        lookup = {obj_id: i + 1 for i, obj_id in enumerate(self.obj_ids)}
        unknown = sorted({int(o) for o in obj_ids} - set(lookup))
        if unknown:
            raise ValueError(f"object ids {unknown} are not among the labelled objects {self.obj_ids}")
        return torch.tensor([lookup[int(o)] for o in obj_ids], dtype=torch.long)

    def view_masks(self) -> torch.Tensor:
        """(C, V) bool: the views each class can be labelled with (all of them for asymmetric objects)."""
        return torch.stack([symmetric_view_mask(self.views, self.sym_rotations[o]) for o in self.obj_ids])

    def __call__(self, obj_ids, R, t) -> tuple[torch.Tensor, torch.Tensor]:
        """Labels of M poses: obj_ids (M,), R (M, 3, 3), t (M, 3) -> view indices (M,), in-plane indices (M,).

        The labelled pose is the ray-relative one, ``R_ray(t)^T @ R`` (module docstring): ``t`` is
        required, so that no caller labels the pose relative to the optical axis by accident.
        """
        R = torch.as_tensor(np.asarray(R), dtype=torch.float64).reshape(-1, 3, 3)
        t = torch.as_tensor(np.asarray(t), dtype=torch.float64).reshape(-1, 3)
        if len(t) != len(R):
            raise ValueError(f"PoseLabeler got {len(R)} rotations but {len(t)} translations")
        behind = (~(t[:, 2] > 0)).nonzero().flatten()
        if len(behind):
            raise ValueError(
                f"PoseLabeler needs objects in front of the camera (t_z > 0 metres), got t[{int(behind[0])}] = "
                f"{t[behind[0]].tolist()}"
            )
        R = ray_relative_rotation(nearest_rotation(R), t) if len(R) else R
        views = torch.zeros(len(R), dtype=torch.long)
        inplanes = torch.zeros(len(R), dtype=torch.long)
        obj_ids = np.asarray(obj_ids, dtype=np.int64).reshape(-1)
        for obj_id in np.unique(obj_ids):  # one batched call per object, not per instance
            rows = torch.from_numpy(np.nonzero(obj_ids == obj_id)[0])
            label = assign_view_inplane(R[rows], self.views, self.inplanes, self.sym_rotations[int(obj_id)])
            views[rows], inplanes[rows] = label.view_idx, label.inplane_idx
        return views, inplanes


def _resize_sample(image: torch.Tensor, K: np.ndarray, image_size: int | None):
    """Resize (3, H, W) to the network's (3, S, S) (``resize_to_network_input``, as detection does); returns
    the image, the scaled K and the (sx, sy) factors."""
    _, h, w = image.shape
    if image_size is None or (h == w == image_size):
        return image, np.asarray(K, dtype=np.float64), (1.0, 1.0)
    sx, sy = image_size / w, image_size / h
    K = scale_intrinsics(K, sx, sy)
    return resize_to_network_input(image, image_size), K, (sx, sy)


def make_sample(
    image: torch.Tensor,
    K: np.ndarray,
    instances: tuple[GtInstance, ...],
    labeler: PoseLabeler,
    image_size: int | None,
    min_visib_fract: float = 0.0,
    scene_id: int = 0,
    im_id: int = 0,
    box: str = "whole",
) -> dict:
    """The sample dict (see module docstring) of one image (3, H, W) in [0, 1] with its instances; ``box``
    is the kind of their boxes (``instance_box``)."""
    check_box_kind(box)
    height, width = image.shape[-2:]
    image, K, (sx, sy) = _resize_sample(image, K, image_size)
    kept, boxes = [], []
    for inst in instances:
        b = instance_box(inst, box, width, height)
        if (inst.obj_id in labeler.sym_rotations and b is not None
                and (inst.visib_fract is None or inst.visib_fract >= min_visib_fract)):
            kept.append(inst)
            boxes.append(b)
    obj_ids = [inst.obj_id for inst in kept]
    R = np.array([inst.R for inst in kept], dtype=np.float64).reshape(-1, 3, 3)
    t = np.array([inst.t for inst in kept], dtype=np.float64).reshape(-1, 3)
    boxes = np.array(boxes, dtype=np.float64).reshape(-1, 4) * [sx, sy, sx, sy]
    views, inplanes = labeler(obj_ids, R, t)
    return {
        "image": image,
        "boxes": torch.as_tensor(boxes, dtype=torch.float32),
        "labels": labeler.class_index(obj_ids),
        "views": views,
        "inplanes": inplanes,
        "obj_ids": torch.as_tensor(obj_ids, dtype=torch.long),
        "R": torch.as_tensor(R, dtype=torch.float32),
        "t": torch.as_tensor(t, dtype=torch.float32),
        "K": torch.as_tensor(K, dtype=torch.float32),
        "visib_fract": torch.tensor([math.nan if i.visib_fract is None else i.visib_fract for i in kept],
                                    dtype=torch.float32),
        "scene_id": scene_id,
        "im_id": im_id,
    }


class BopDetectionDataset(Dataset):
    """Labelled samples of a BOP dataset split: a synthetic one written by ``write_synthetic_dataset``
    or a real one. Instances of objects the labeler does not know are left out."""

    def __init__(
        self,
        root: str | Path,
        labeler: PoseLabeler,
        split: str = "train",
        image_size: int | None = None,
        min_visib_fract: float = 0.0,
        box: str = "whole",
    ):
        self.frames = load_frames(root, split)
        if not self.frames:
            raise ValueError(f"{Path(root) / split}: no frames")
        self.labeler, self.image_size, self.min_visib_fract = labeler, image_size, min_visib_fract
        self.box = check_box_kind(box)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> dict:
        frame = self.frames[index]
        return make_sample(frame.read_rgb(), frame.K, frame.instances, self.labeler, self.image_size,
                           self.min_visib_fract, frame.scene_id, frame.im_id, self.box)


class SyntheticSceneDataset(Dataset):
    """``length`` freshly generated scenes of stream ``seed`` (scene i is ``generator.generate(seed, i)``).

    Safe in DataLoader workers, fork- or spawn-started: the generator opens a GL context in the process
    that renders, never using one inherited from the parent.
    """

    def __init__(self, generator: SceneGenerator, labeler: PoseLabeler, length: int, seed: int = 0,
                 image_size: int | None = None, box: str = "whole"):
        self.generator, self.labeler, self.length, self.seed = generator, labeler, length, seed
        self.image_size, self.box = image_size, check_box_kind(box)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < self.length:
            raise IndexError(index)
        scene = self.generator.generate(self.seed, index)
        image = torch.from_numpy(scene.rgb).permute(2, 0, 1).float() / 255
        return make_sample(image, scene.K, scene.instances, self.labeler, self.image_size, im_id=index,
                           box=self.box)


def collate_detection(batch: list[dict]) -> tuple[torch.Tensor, list[dict]]:
    """Stack images (B, 3, S, S); the per-image targets stay a list (M differs per image)."""
    images = torch.stack([sample["image"] for sample in batch])
    targets = [{k: v for k, v in sample.items() if k != "image"} for sample in batch]
    return images, targets
