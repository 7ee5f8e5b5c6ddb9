"""Where training and validation samples come from: a BOP dataset's CAD models rendered into synthetic scenes.
(The scenes themselves are ``ssd6d.data.synthetic_scenes``'s; a written dataset ``ssd6d.data.synthetic_dataset``'s.)

``SyntheticTrainingData`` checks the dataset root and object ids first (cheap, before any mesh is loaded),
then builds the labeler and scene generator. Training batches come one of three ways, named by ``batches``
(the data group chosen: ``data=composed``, ``online`` or ``pregenerated``; ``batch_source``):

- ``"composed"`` (the default, ``conf/data/composed.yaml``): composed on the training device from a
  per-view render bank (``ssd6d.render.view_bank``, cached on disk) over background crops
  (``ssd6d.data.compose``); no rendering in the training loop and no two batches alike;
- ``"online"``: whole scenes rendered on the fly in the DataLoader workers (scene ``i`` of stream ``seed``);
- ``"pregenerated"``: whole scenes written once to the BOP folder ``folder`` (resumable), then read back.

An experiment's ``data.compose`` settings do not switch the source: with ``data=pregenerated`` they are
unused (a warning says so), so the group named on the command line decides.

The validation set is always held out and made of full 3D renders: ``val_images`` scenes of another
stream, so the composition's approximations are measured, not assumed. All labels are ray-relative
(``PoseLabeler``). Samples are ``ssd6d.data.dataset`` dicts with images resized to ``image_size`` squared.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ssd6d.data.backgrounds import BackgroundPool, background_tensor
from ssd6d.data.bop import load_models, load_models_info
from ssd6d.data.camera import scale_intrinsics, training_intrinsics
from ssd6d.data.compose import CompositionConfig, SceneComposer
from ssd6d.data.cutouts import load_cutouts
from ssd6d.data.dataset import BopDetectionDataset, PoseLabeler, SyntheticSceneDataset, check_box_kind
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator
from ssd6d.geometry.views import ViewConfig
from ssd6d.infer.tiles import tile_windows
from ssd6d.render.view_bank import ViewBank, ViewBankConfig, load_or_render_view_bank
from ssd6d.training.batches import (
    CollateWithTargets,
    ComposedBatches,
    LoaderBatches,
    TrainingBatch,
    training_loader,
)

# The validation stream's seed is the training seed plus this: scenes (seed, i) never repeat across streams.
VALIDATION_SEED_OFFSET = 1_000_003


def check_dataset_objects(root: str | Path, obj_ids: list[int] | None) -> list[int]:
    """The object ids to train on: ``obj_ids`` (all of the dataset's models when None), checked to exist
    in ``root/models/models_info.json``. Raises FileNotFoundError or ValueError naming root and ids."""
    root = Path(root)
    info = root / "models" / "models_info.json"
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} does not exist (expected a BOP dataset folder with "
                                "models/models_info.json)")
    if not info.is_file():
        raise FileNotFoundError(f"dataset root {root} is not a BOP dataset: {info} not found")
    available = sorted(load_models_info(info))
    if obj_ids is None:
        return available
    wanted = [int(i) for i in obj_ids]
    unknown = sorted(set(wanted) - set(available))
    if unknown or not wanted:
        raise ValueError(f"object ids {unknown or wanted} are not models of {root} (it has {available})")
    return sorted(set(wanted))


BATCH_SOURCES = ("composed", "online", "pregenerated")


def batch_source(batches: str | None, compose: dict | None, folder: str | Path | None) -> str:
    """Where the training batches come from: ``batches`` (one of ``BATCH_SOURCES``, as the data group names it),
    or for None the one the other arguments imply (composed with ``compose``, pregenerated with a ``folder``,
    else online). ValueError when a setting contradicts it: it names the setting and the group to choose."""
    if batches is None:
        if compose is not None and folder is not None:
            raise ValueError(f"data.compose and data.folder={folder} are both set: say which one trains with "
                             "batches='composed' or 'pregenerated'")
        return "composed" if compose is not None else "pregenerated" if folder is not None else "online"
    if batches not in BATCH_SOURCES:
        raise ValueError(f"data.batches must be one of {BATCH_SOURCES}, got {batches!r}")
    if batches == "composed" and compose is None:
        raise ValueError("data.batches=composed needs the data.compose settings (conf/data/composed.yaml); "
                         "choose data=online to render whole scenes instead")
    if batches == "pregenerated" and folder is None:
        raise ValueError("data.batches=pregenerated needs data.folder=/path/to/the/synthetic/dataset")
    if batches != "pregenerated" and folder is not None:
        raise ValueError(f"data.folder={folder} is set, but the training batches are {batches} "
                         f"(data={batches}): choose data=pregenerated to train on that folder")
    return batches


# ``compose`` keys that are not CompositionConfig fields: the bank's and how it is built and fed
_BANK_AND_RUNTIME_KEYS = {"bank_view_level", "bank_distances", "crop_size", "num_lights", "max_lights",
                          "material_jitter", "cache_dir", "workers", "max_backgrounds", "prefetch", "cutout_dir",
                          "max_cutouts"}


def _given(settings: Mapping, *keys: str, **renamed: str) -> dict:
    """The ``keys`` that ``settings`` sets (``renamed``: callee argument -> settings key), passed on so that an
    unset one takes the callee's own default: one source for each (ViewBankConfig's crop_size, ...)."""
    picked = {key: settings[key] for key in keys if key in settings}
    return picked | {arg: settings[key] for arg, key in renamed.items() if key in settings}


def centre_tile_camera(K: np.ndarray, width: int, height: int, tiles: int) -> tuple[np.ndarray, tuple[int, int]]:
    """The intrinsics and (width, height) of the centre tile of a camera's ``tiles`` x ``tiles`` grid
    (``ssd6d.infer.tiles.tile_windows``; for an even n, the tile nearest the centre): K with its principal
    point moved to the tile's corner; the camera itself for ``tiles`` = 1."""
    windows = tile_windows(width, height, tiles)
    x0, y0, x1, y1 = windows[len(windows) // 2].tolist()
    return K - np.array([[0, 0, x0], [0, 0, y0], [0, 0, 0]], float), (x1 - x0, y1 - y0)


class SyntheticTrainingData:
    """Synthetic scenes of the models of BOP dataset ``root``.

    Args:
        root: a BOP dataset root whose ``models/`` are rendered.
        image_size: the network input side S; renders of ``width`` x ``height`` are resized to S x S.
        obj_ids: objects to train on (None = all of ``root``'s models).
        num_images: training images (the length of an epoch).
        val_images: held-out validation images.
        seed: the training stream; the validation stream is ``seed + VALIDATION_SEED_OFFSET``.
        folder: None renders online; a path writes (or completes) a BOP dataset there and reads it.
        workers: render processes when pre-generating ``folder``.
        background_dir: folder of background photos (None = scikit-image's photographs).
        width, height: the render size; the dataset's camera is scaled to it.
        camera: the dataset's camera (``ssd6d.data.camera.dataset_camera``): None = ``root/camera.json``, a
            camera.json path (relative to ``root`` unless absolute), or its fields (fx, fy, cx, cy, width, height).
        tiles: n > 1 renders only the centre tile of the ``width`` x ``height`` camera's n x n grid
            (``ssd6d.infer.tiles``): the same focal lengths on a crop, so objects fill more of the network
            input; detection then cuts test images into the same tiles (the checkpoint's meta ``tiles``).
        views: the view sphere and in-plane bins of the labels and the pose sampling (``ViewConfig``, or
            a ``conf/views`` mapping).
        scene: further ``SceneConfig`` fields (min_objects, max_objects, distance_range, ...).
        box: the instances' boxes, of the whole object ("whole": what the box -> translation step assumes)
            or of its visible part ("visible"); training and validation alike (``ssd6d.data.dataset``).
        compose: None, or the composed-batch settings: the bank's ``bank_view_level`` (None =
            ``views.level``), ``bank_distances`` (None = the geometric mean of ``distance_range``),
            ``crop_size``, ``num_lights``, ``max_lights``, ``material_jitter``; ``cache_dir`` (None = no
            cache), ``workers`` (bank render processes), ``max_backgrounds``, ``prefetch``; every other key
            is a ``CompositionConfig`` field (randomization of the composed scenes).
        batches: "composed", "online" or "pregenerated" (``batch_source``; None = what ``compose`` and
            ``folder`` imply). ``compose`` is unused, with a warning, unless the batches are composed.
    """

    def __init__(
        self,
        root: str | Path,
        image_size: int,
        obj_ids: list[int] | None = None,
        num_images: int = 20000,
        val_images: int = 64,
        seed: int = 0,
        folder: str | Path | None = None,
        workers: int = 0,
        background_dir: str | Path | None = None,
        width: int = 640,
        height: int = 480,
        tiles: int = 1,
        views: ViewConfig | dict | None = None,
        scene: dict | None = None,
        compose: dict | None = None,
        box: str = "whole",
        batches: str | None = None,
        camera: str | Path | dict | None = None,
    ):
        self.batches = batch_source(batches, compose, folder)
        if self.batches != "composed" and compose is not None:
            # an experiment's composition settings (e.g. +exp=demo's) lose to the group named (data=pregenerated)
            warnings.warn(f"data.batches={self.batches}: the data.compose settings are not used (training batches "
                          f"are {self.batches} scenes, not composed ones)", stacklevel=2)
            compose = None
        self.root = Path(root).resolve()
        self.obj_ids = check_dataset_objects(self.root, obj_ids)
        if num_images < 1 or val_images < 1:
            raise ValueError(f"need num_images >= 1 and val_images >= 1, got {num_images}, {val_images}")
        self.image_size, self.num_images, self.val_images, self.seed = image_size, num_images, val_images, seed
        self.folder = Path(folder).resolve() if folder is not None else None
        self.workers, self.box = workers, check_box_kind(box)
        scene = dict(scene or {})
        if "distance_range" in scene:
            scene["distance_range"] = tuple(scene["distance_range"])
        views = ViewConfig.of(views)
        camera_K = training_intrinsics(self.root, camera, width, height)  # the whole camera, at width x height
        K, render_size = centre_tile_camera(camera_K, width, height, tiles)
        config = SceneConfig(width=render_size[0], height=render_size[1], views=views, **scene)
        models = load_models(self.root, obj_ids=self.obj_ids)
        self.models, self.scene_config, self.background_dir = models, config, background_dir
        self.compose = dict(compose) if compose is not None else None
        self._bank: ViewBank | None = None
        self.labeler = PoseLabeler(models, views)
        self.generator = SceneGenerator(models, config, BackgroundPool(background_dir), K=K)
        self.meta = {
            "obj_ids": self.obj_ids, **views.to_meta(), "image_size": image_size,
            # the whole camera (detection scales it to each image, then cuts the tiles)
            "K": camera_K.tolist(), "width": width, "height": height, "tiles": tiles,
            "dataset_root": str(self.root), "box": self.box,
        }

    def prepare(self) -> None:
        """Render (and cache) the view bank, or write the missing images of the pre-generated folder
        (nothing to do when rendering online). Call it on one process only; the others wait for it."""
        if self.compose is not None:
            self.view_bank()
        elif self.folder is not None:
            write_synthetic_dataset(self.folder, self.generator, self.num_images, self.seed, self.workers)

    def bank_config(self) -> ViewBankConfig:
        c, scene = self.compose, self.scene_config
        distances = c.get("bank_distances") or [math.sqrt(scene.distance_range[0] * scene.distance_range[1])]
        level = c.get("bank_view_level")
        return ViewBankConfig(view_level=scene.views.level if level is None else level,
                              hemisphere=scene.views.hemisphere, distances=tuple(float(d) for d in distances),
                              **_given(c, "crop_size", "num_lights", "max_lights", "material_jitter"))

    def view_bank(self) -> ViewBank:
        if self._bank is None:
            self._bank = load_or_render_view_bank({i: m.mesh for i, m in self.models.items()}, self.bank_config(),
                                                  **_given(self.compose, "cache_dir", "workers"))
        return self._bank

    def composer(self, device: torch.device | str = "cpu") -> SceneComposer:
        """The ``SceneComposer`` of these objects at the network input size, with the training K scaled
        to it (as the validation renders are resized)."""
        scene, S = self.scene_config, self.image_size
        K = scale_intrinsics(self.generator.K, S / scene.width, S / scene.height)
        config = CompositionConfig(
            image_size=S, min_objects=scene.min_objects, max_objects=scene.max_objects,
            distance_range=scene.distance_range, border_margin=scene.border_margin,
            inplane_min_deg=scene.views.inplane_min_deg, inplane_max_deg=scene.views.inplane_max_deg,
            min_visib_fract=scene.min_visib_fract, min_visib_pixels=scene.min_visib_pixels, box=self.box,
            cluster_p=scene.cluster_p, cluster_spread=scene.cluster_spread,
            **{key: tuple(v) if isinstance(v, list) else v for key, v in self.compose.items()
               if key not in _BANK_AND_RUNTIME_KEYS},
        )
        backgrounds = background_tensor(BackgroundPool(self.background_dir), min(2 * S, 512),
                                        seed=self.seed, **_given(self.compose, max_images="max_backgrounds"))
        cutout_dir = self.compose.get("cutout_dir")
        cutouts = (load_cutouts(Path(cutout_dir).expanduser(), seed=self.seed,
                                **_given(self.compose, max_images="max_cutouts"))
                   if cutout_dir and config.cutout_p > 0 else None)  # none read while they are off
        return SceneComposer(self.view_bank(), self.labeler, backgrounds, torch.from_numpy(K), config, device,
                             cutouts)

    def train_batches(self, collate: CollateWithTargets, batch_size: int, num_workers: int = 0,
                      rank: int = 0, world_size: int = 1,
                      device: torch.device | str = "cpu") -> Callable[[int], Iterator[TrainingBatch]]:
        """The training batches, ``batches(first_step)`` (see ``ssd6d.training.batches``)."""
        if self.compose is not None:
            return ComposedBatches(self.composer(device), collate.priors, batch_size, self.seed, rank,
                                   collate.iou_threshold, **_given(self.compose, "prefetch"))
        return LoaderBatches(training_loader(self.train_dataset(), collate, batch_size, num_workers, self.seed,
                                             rank, world_size))

    def train_dataset(self) -> Dataset:
        if self.folder is not None:
            return BopDetectionDataset(self.folder, self.labeler, "train", self.image_size, box=self.box)
        return SyntheticSceneDataset(self.generator, self.labeler, self.num_images, self.seed, self.image_size,
                                     self.box)

    def val_dataset(self) -> Dataset:
        return SyntheticSceneDataset(self.generator, self.labeler, self.val_images,
                                     self.seed + VALIDATION_SEED_OFFSET, self.image_size, self.box)
