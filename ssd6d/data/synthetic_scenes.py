"""Synthetic training scenes: CAD models at random poses rendered over background photos.

Each scene holds 1..N objects of a dataset, sampled as the picture shows them: the ray-relative pose
``R_rel`` (the on-axis pose that looks the same, see ``ssd6d.geometry.rotation``) has its view direction
uniform on the configured view sphere (upper hemisphere by default) and its in-plane angle uniform within
the binned range; the centre lies anywhere in the image, the distance uniform in a range; the pose is
``R = R_ray(t) @ R_rel``. So every instance's ray-relative (view, in-plane) label, the one
``ssd6d.data.dataset.PoseLabeler`` gives, is in range at ``config.views.level``. Scenes are rendered with random
light over a random background crop; optionally (``max_distractors``) among textured clutter shapes that hide the
objects and are hidden by them, and (``photometric``) under the training's photometric randomization
(``ssd6d.data.augment.PhotometricAugment``: colour shifts, gamma, blur, noise, JPEG), so that held-out scenes
are not judged on clean renders, and (``outline_noise``) smoothly warped, so that no outline is pixel-exact. Every
kept instance carries its full and visible boxes (xyxy pixels) and its visible fraction; instances below
``min_visib_fract`` are dropped and the scene is rendered again without them, so no unlabelled object is left in
the image.

A scene is a pure function of ``(seed, index)``: the generator is deterministic and parallel workers
never need to coordinate. Scenes are made here and used in memory (training's online and validation renders);
``ssd6d.data.synthetic_dataset`` writes them as a BOP folder (``python -m ssd6d.synth``). Conventions as in
``ssd6d``: metres, ``x_cam = R @ x_model + t``, OpenCV camera.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from kornia.geometry.transform import rotate

from ssd6d.data.backgrounds import BackgroundPool
from ssd6d.data.bop import GtInstance, ObjectModel
from ssd6d.data.camera import scale_intrinsics
from ssd6d.data.cutouts import SPLITS as CUTOUT_SPLITS
from ssd6d.data.cutouts import load_cutouts
from ssd6d.data.textures import procedural_textures
from ssd6d.geometry.boxes import boxes_of_masks
from ssd6d.geometry.camera import backproject_points, project_points, transform_points
from ssd6d.geometry.rotation import nearest_view_inplane, ray_rotation, rotation_from_view_inplane
from ssd6d.geometry.views import ViewConfig

# LM-O's Kinect (its camera.json): the camera of a SceneGenerator given none. Training gives the dataset's
# own (ssd6d.data.camera.training_intrinsics).
KINECT_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
KINECT_WIDTH, KINECT_HEIGHT = 640, 480


def scaled_kinect_K(width: int, height: int) -> np.ndarray:
    """The LM-O Kinect intrinsics scaled to ``width x height`` (principal point at the same relative place)."""
    return scale_intrinsics(KINECT_K, width / KINECT_WIDTH, height / KINECT_HEIGHT)


def check_counts_and_distances(min_objects: int, max_objects: int, distance_range: tuple[float, float]) -> None:
    """Raise ValueError unless 1 <= min_objects <= max_objects and 0 < near <= far (metres)."""
    if not 1 <= min_objects <= max_objects:
        raise ValueError(f"need 1 <= min_objects <= max_objects, got {min_objects}, {max_objects}")
    lo, hi = distance_range
    if not 0 < lo <= hi:
        raise ValueError(f"distance_range must be 0 < near <= far metres, got {distance_range}")


@dataclass(frozen=True)
class SceneConfig:
    """What a synthetic scene looks like. Angles in degrees, distances in metres."""

    width: int = 640
    height: int = 480
    min_objects: int = 1
    max_objects: int = 4
    distance_range: tuple[float, float] = (0.35, 1.5)
    views: ViewConfig = ViewConfig()  # poses are sampled so that every label is in its in-plane range
    min_visib_fract: float = 0.3
    min_visib_pixels: int = 50
    # The object's centre is sampled within this margin (fraction of the image) around the image,
    # so objects cut by the border appear too.
    border_margin: float = 0.05
    # A share cluster_p of the scenes gathers its objects around one random point of the image (each off it
    # by a normal of cluster_spread of the image's side per axis), so they hide each other as on LM-O's
    # tabletop; the others spread them uniformly.
    cluster_p: float = 0.0
    cluster_spread: float = 0.12
    # Clutter: 0..max_distractors textured shapes (boxes, cylinders, ellipsoids, capsules; largest side in
    # distractor_size metres), each beside a random object and mostly in front of it (as on LM-O's crowded
    # tabletops): they occlude and are occluded, and are not labelled.
    max_distractors: int = 0
    distractor_size: tuple[float, float] = (0.04, 0.15)
    photometric: bool = False  # the training's photometric augmentation on each image (seeded per scene)
    # Outlines that are not pixel-exact, as on real photos (where a mesh's outline at its ground-truth pose lies a
    # median 1.6 px from the image's edges, against 0.3 px on renders): the image is warped by a smooth random
    # displacement field of this standard deviation per axis (pixels), interpolated from draws outline_noise_scale
    # pixels apart, so no rigid pose aligns an outline exactly. The labels are those of the unwarped render.
    outline_noise: float = 0.0
    outline_noise_scale: float = 96.0
    # Clutter that looks like things: 0..max_cutouts pictures of other things (``ssd6d.data.cutouts``; split
    # cutout_split of the folder cutout_dir) pasted on the background, behind the objects, each turned at random
    # and cutout_size pixels on its longer side. Real photos' clutter is mistaken for the objects far more often
    # than rendered shapes are; held-out scenes with these show that failure (cut-outs of "held_out" were never
    # trained on).
    cutout_dir: str | None = None
    max_cutouts: int = 0
    cutout_size: tuple[int, int] = (30, 150)
    cutout_split: str = "held_out"

    def __post_init__(self):
        check_counts_and_distances(self.min_objects, self.max_objects, self.distance_range)
        check_clustering(self.cluster_p, self.cluster_spread)
        if self.outline_noise < 0 or self.outline_noise_scale < 1:
            raise ValueError(f"need outline_noise >= 0 and outline_noise_scale >= 1 pixel, got {self.outline_noise}, "
                             f"{self.outline_noise_scale}")
        lo, hi = self.distractor_size
        if self.max_distractors < 0 or not 0 < lo <= hi:
            raise ValueError(f"need max_distractors >= 0 and 0 < distractor_size[0] <= [1] metres, got "
                             f"{self.max_distractors}, {self.distractor_size}")
        if self.max_cutouts < 0 or (self.max_cutouts and not self.cutout_dir) or not 0 < self.cutout_size[0] <= \
                self.cutout_size[1] or self.cutout_split not in CUTOUT_SPLITS:
            raise ValueError(f"need max_cutouts >= 0 (> 0 only with a cutout_dir), 0 < cutout_size[0] <= [1] pixels "
                             f"and cutout_split in {CUTOUT_SPLITS}, got {self.max_cutouts}, {self.cutout_dir!r}, "
                             f"{self.cutout_size}, {self.cutout_split!r}")
        object.__setattr__(self, "views", ViewConfig.of(self.views))  # a conf/views mapping is accepted


@dataclass(frozen=True)
class SynthScene:
    """One generated image with its ground truth."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = background
    K: np.ndarray  # (3, 3)
    instances: tuple[GtInstance, ...]


def sample_view_directions(rng: np.random.Generator, n: int, hemisphere: bool) -> np.ndarray:
    """``n`` directions uniform on the unit sphere (``z >= 0`` half when ``hemisphere``). Returns (n, 3)."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if hemisphere:
        v[:, 2] = np.abs(v[:, 2])
    return v


def sample_ray_relative_rotations(rng: np.random.Generator, n: int, config: SceneConfig) -> np.ndarray:
    """``n`` ray-relative rotations (n, 3, 3): view uniform on the (hemi)sphere, in-plane angle uniform in
    the binned range.

    The in-plane angle is drawn relative to the sampled view; relative to its nearest discrete view (at
    ``config.views.level``) it moves, far near the poles where "up" turns fast, and may leave the binned
    range (about 1 % of the poses at level 3, 7 % at level 1). Such rotations are drawn again, so every
    pose has an in-range label at that level.
    """
    views, bins = config.views.views().double(), config.views.inplanes().double()
    R = np.empty((n, 3, 3))
    todo = np.arange(n)
    while len(todo):
        directions = sample_view_directions(rng, len(todo), config.views.hemisphere)
        inplane = np.radians(rng.uniform(*config.views.inplane_range_deg, size=len(todo)))
        R[todo] = rotation_from_view_inplane(torch.from_numpy(directions), torch.from_numpy(inplane)).numpy()
        todo = todo[~nearest_view_inplane(torch.from_numpy(R[todo]), views, bins).in_range.numpy()]
    return R


def check_clustering(cluster_p: float, cluster_spread: float) -> None:
    if not 0 <= cluster_p <= 1 or cluster_spread <= 0:
        raise ValueError(f"cluster_p must be in [0, 1] and cluster_spread > 0, got {cluster_p}, {cluster_spread}")


def sample_poses(rng: np.random.Generator, n: int, config: SceneConfig, K: np.ndarray, cluster: bool = False):
    """Random poses as the picture shows them: a ray-relative rotation ``R_rel`` (see
    ``sample_ray_relative_rotations``), the centre anywhere in the image (with a margin around it), depth
    uniform in the distance range, and ``R = R_ray(t) @ R_rel``. ``cluster``: the scene's objects, so with
    probability ``cluster_p`` gathered around one point (``SceneConfig``). Returns R (n, 3, 3), t (n, 3) metres."""
    R_rel = sample_ray_relative_rotations(rng, n, config)
    m = config.border_margin
    u = rng.uniform(-m, 1 + m, size=n)
    v = rng.uniform(-m, 1 + m, size=n)
    if cluster and config.cluster_p > 0 and rng.uniform() < config.cluster_p:  # no draw when off: streams stay
        centre = rng.uniform(-m, 1 + m, size=2)
        u, v = (np.clip(c + config.cluster_spread * rng.normal(size=n), -m, 1 + m) for c in centre)
    u, v = u * config.width, v * config.height
    z = rng.uniform(*config.distance_range, size=n)
    uv = torch.from_numpy(np.stack([u, v], axis=1))[None]
    t = backproject_points(uv, torch.from_numpy(z)[None], torch.from_numpy(np.asarray(K, np.float64)))[0].numpy()
    return ray_rotation(torch.from_numpy(t)).numpy() @ R_rel, t


DISTRACTOR_ID = 1_000_000  # renderer ids of the distractor meshes start here, beyond any dataset's objects
DISTRACTOR_MESHES = 16


def distractor_meshes(count: int, size_range: tuple[float, float], seed: int = 0) -> list[trimesh.Trimesh]:
    """``count`` clutter meshes (boxes, cylinders, ellipsoids, capsules in turn; largest side uniform in
    ``size_range`` metres), vertex-coloured with ``ssd6d.data.textures.procedural_textures`` wrapped around
    them (a spherical map of each vertex's direction from the centre). Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    textures = procedural_textures(torch.Generator().manual_seed(seed), count, 64).permute(0, 2, 3, 1).numpy()
    meshes = []
    for i in range(count):
        kind = i % 4
        if kind == 0:
            mesh = trimesh.creation.box(extents=rng.uniform(0.3, 1.0, 3))
        elif kind == 1:
            mesh = trimesh.creation.cylinder(radius=rng.uniform(0.15, 0.5), height=rng.uniform(0.4, 1.0), sections=32)
        elif kind == 2:
            mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
            mesh.apply_scale(rng.uniform(0.4, 1.0, 3))
        else:
            mesh = trimesh.creation.capsule(height=rng.uniform(0.3, 0.8), radius=rng.uniform(0.15, 0.35))
        mesh = mesh.subdivide_to_size(max_edge=0.05 * float(mesh.extents.max()))  # vertices to carry colour
        mesh.apply_scale(rng.uniform(*size_range) / float(mesh.extents.max()))
        mesh.apply_translation(-mesh.bounds.mean(0))
        d = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True).clip(1e-9)
        u = ((np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi) + 0.5) * 63).astype(int)
        v = (np.arccos(d[:, 2].clip(-1, 1)) / np.pi * 63).astype(int)
        colours = (textures[i][v, u] * 255).round().astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(
            [colours, np.full((len(colours), 1), 255, np.uint8)], axis=1))
        meshes.append(mesh)
    return meshes


def smoothly_warped(rng: np.random.Generator, image: np.ndarray, sigma: float, scale: float) -> np.ndarray:
    """``image`` (H, W, C) resampled (bilinear) at each pixel moved by a smooth random displacement: per axis a
    normal of ``sigma`` pixels, interpolated (cubic) from independent draws ``scale`` pixels apart."""
    from scipy.ndimage import map_coordinates, zoom

    h, w = image.shape[:2]
    coarse = rng.standard_normal((2, int(np.ceil(h / scale)) + 3, int(np.ceil(w / scale)) + 3))
    field = np.stack([zoom(c, scale, order=3)[:h, :w] for c in coarse])
    field *= sigma / field.reshape(2, -1).std(1)[:, None, None]
    grid = np.mgrid[:h, :w].astype(np.float64) + field
    return np.stack([map_coordinates(image[..., c].astype(np.float64), grid, order=1, mode="nearest")
                     for c in range(image.shape[2])], axis=-1)


def _box_of_mask(mask: np.ndarray) -> np.ndarray:
    """Tight xyxy box (4,) float64 of a boolean (H, W) mask (``ssd6d.geometry.boxes.boxes_of_masks``); a kept
    instance always has pixels, so an empty mask is a bug: ValueError."""
    box = boxes_of_masks(torch.from_numpy(np.ascontiguousarray(mask))).numpy().astype(np.float64)
    if np.isnan(box).any():
        raise ValueError("_box_of_mask: the mask is empty (an instance without pixels has no box)")
    return box


class SceneGenerator:
    """Renders synthetic scenes of ``models`` over ``backgrounds``.

    The renderer is created on first use in the process that uses it (never inherited through fork: an EGL
    context created before a fork hangs the child's first render on Mesa).
    """

    def __init__(
        self,
        models: dict[int, ObjectModel],
        config: SceneConfig = SceneConfig(),
        backgrounds: BackgroundPool | None = None,
        K: np.ndarray | None = None,
    ):
        if not models:
            raise ValueError("SceneGenerator needs at least one object model")
        self.models = models
        self.obj_ids = sorted(models)
        self.config = config
        self.backgrounds = backgrounds if backgrounds is not None else BackgroundPool()
        self.K = np.asarray(K if K is not None else scaled_kinect_K(config.width, config.height), float)
        self._check_objects_can_be_visible()
        self._renderer = None
        self._renderer_pid = None
        self._surface_samples: dict[int, np.ndarray] = {}
        self._photometric = None
        self._cutouts = None

    def _check_objects_can_be_visible(self) -> None:
        """ValueError when no instance could ever keep ``min_visib_pixels``: every scene would come out empty.
        Bound: the largest object at the nearest distance covers at most a square of its projected diameter."""
        cfg = self.config
        diameter = max(m.diameter for m in self.models.values())
        nearest = cfg.distance_range[0]
        side = diameter * float(self.K[[0, 1], [0, 1]].max()) / max(nearest - diameter / 2, 1e-6)
        bound = min(cfg.width * cfg.height, side**2)
        if bound < cfg.min_visib_pixels:
            raise ValueError(
                f"scenes of {cfg.width} x {cfg.height} pixels cannot show any object: the largest one "
                f"({diameter * 1000:.0f} mm) covers at most {bound:.0f} pixels at the nearest distance {nearest} m, "
                f"fewer than min_visib_pixels={cfg.min_visib_pixels}; use larger images, nearer objects or a "
                "smaller min_visib_pixels"
            )

    @property
    def renderer(self):
        from ssd6d.render.renderer import Renderer

        if self._renderer is None or self._renderer_pid != os.getpid():
            meshes = {i: m.mesh for i, m in self.models.items()}
            if self.config.max_distractors:
                meshes.update((DISTRACTOR_ID + i, mesh) for i, mesh in enumerate(
                    distractor_meshes(DISTRACTOR_MESHES, self.config.distractor_size)))
            self._renderer = Renderer(meshes, self.config.width, self.config.height)
            self._renderer_pid = os.getpid()
        return self._renderer

    def __getstate__(self):  # a renderer never travels to another process
        state = self.__dict__.copy()
        state["_renderer"] = state["_renderer_pid"] = None
        return state

    def generate(self, seed: int, index: int) -> SynthScene:
        """The scene number ``index`` of the stream ``seed`` (deterministic)."""
        from ssd6d.render.lights import random_light

        cfg = self.config
        rng = np.random.default_rng([seed, index])
        n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
        obj_ids = [self.obj_ids[i] for i in rng.integers(len(self.obj_ids), size=n)]
        R, t = sample_poses(rng, n, cfg, self.K, cluster=True)
        light = random_light(rng)
        background = self._with_cutouts(np.random.default_rng([seed, index, 2]),  # a stream of its own
                                        self.backgrounds.sample(rng, cfg.width, cfg.height))
        clutter = self._distractors(rng, t)  # draws nothing without distractors: older streams stay as they were

        result = self._render(obj_ids, R, t, light, clutter)
        visib_fract = self._visible_fraction(obj_ids, R, t, result.masks_full[:n], result.masks_visib[:n])
        keep = (visib_fract >= cfg.min_visib_fract) & (
            result.masks_visib[:n].reshape(n, -1).sum(1) >= cfg.min_visib_pixels
        )
        if not keep.all():  # re-render without the dropped ones, so nothing unlabelled stays in the image
            obj_ids = [o for o, k in zip(obj_ids, keep) if k]
            R, t, visib_fract = R[keep], t[keep], visib_fract[keep]
            result = self._render(obj_ids, R, t, light, clutter) if obj_ids else None
            if result is not None:  # removing occluders only uncovers: recount
                m = len(obj_ids)
                visib_fract = self._visible_fraction(obj_ids, R, t, result.masks_full[:m], result.masks_visib[:m])

        if result is None:
            return SynthScene(self._photometric_jitter(rng, background),
                              np.zeros((cfg.height, cfg.width), np.float32), self.K, ())
        foreground = result.depth > 0
        rgb = np.where(foreground[..., None], np.clip(result.rgb * 255 + 0.5, 0, 255), background)
        if cfg.outline_noise:  # a stream of its own: the scene's other draws stay those of the unwarped stream
            rgb = smoothly_warped(np.random.default_rng([seed, index, 1]), rgb, cfg.outline_noise,
                                  cfg.outline_noise_scale)
        rgb = self._photometric_jitter(rng, rgb.astype(np.uint8))
        instances = tuple(
            GtInstance(
                obj_id=obj_id,
                R=R[i].astype(np.float64),
                t=t[i].astype(np.float64),
                bbox_obj=_box_of_mask(result.masks_full[i]),
                bbox_visib=_box_of_mask(result.masks_visib[i]),
                visib_fract=float(visib_fract[i]),
            )
            for i, obj_id in enumerate(obj_ids)
        )
        return SynthScene(rgb.astype(np.uint8), result.depth.astype(np.float32), self.K, instances)

    def _distractors(self, rng: np.random.Generator, t_objects: np.ndarray) -> tuple[list[int], np.ndarray, np.ndarray]:
        """(renderer ids, R (D, 3, 3), t (D, 3)) of this scene's 0..max_distractors clutter shapes: each one
        within ~10 cm sideways of a random object of ``t_objects`` (N, 3), at 0.75..1.05 of its depth."""
        cfg = self.config
        if not cfg.max_distractors:
            return [], np.zeros((0, 3, 3)), np.zeros((0, 3))
        count = int(rng.integers(0, cfg.max_distractors + 1))
        ids = [DISTRACTOR_ID + int(i) for i in rng.integers(DISTRACTOR_MESHES, size=count)]
        R = sample_poses(rng, count, cfg, self.K)[0]
        near = t_objects[rng.integers(len(t_objects), size=count)]
        t = near * rng.uniform(0.75, 1.05, size=(count, 1)) + np.pad(rng.normal(0.0, 0.06, (count, 2)), ((0, 0), (0, 1)))
        return ids, R, t

    def _with_cutouts(self, rng: np.random.Generator, background: np.ndarray) -> np.ndarray:
        """``background`` (H, W, 3) uint8 with 0..max_cutouts cut-outs pasted on it (``SceneConfig``)."""
        cfg = self.config
        if not cfg.max_cutouts:
            return background
        if self._cutouts is None:
            self._cutouts = load_cutouts(cfg.cutout_dir, size=max(cfg.cutout_size), split=cfg.cutout_split)
        out = torch.from_numpy(background).permute(2, 0, 1).float()
        H, W = background.shape[:2]
        for _ in range(int(rng.integers(0, cfg.max_cutouts + 1))):
            side = int(rng.integers(cfg.cutout_size[0], cfg.cutout_size[1] + 1))
            picture = self._cutouts[int(rng.integers(len(self._cutouts)))].float()[None]
            picture = rotate(picture, torch.tensor([float(rng.uniform(-180, 180))]))
            picture = torch.nn.functional.interpolate(picture, size=(side, side), mode="bilinear",
                                                      antialias=True, align_corners=False)[0]
            x, y = int(rng.integers(-side // 2, W - side // 2)), int(rng.integers(-side // 2, H - side // 2))
            x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + side, W), min(y + side, H)
            piece = picture[:, y0 - y: y1 - y, x0 - x: x1 - x]
            alpha = piece[3:] / 255.0  # premultiplied: colour + (1 - alpha) x what lies under it
            out[:, y0:y1, x0:x1] = piece[:3] + (1 - alpha) * out[:, y0:y1, x0:x1]
        return out.clamp(0, 255).round().byte().permute(1, 2, 0).numpy()

    def _render(self, obj_ids, R, t, light, clutter):
        """The objects (first) and the clutter rendered together, so that they occlude each other."""
        ids, R_d, t_d = clutter
        return self.renderer.render(list(obj_ids) + ids, np.concatenate([R, R_d]), np.concatenate([t, t_d]), self.K,
                                    light=light)

    def _photometric_jitter(self, rng: np.random.Generator, rgb: np.ndarray) -> np.ndarray:
        """``rgb`` (H, W, 3) uint8 through the training's photometric augmentation when ``photometric`` (torch's
        global generator, which it draws from, seeded from ``rng`` and restored)."""
        if not self.config.photometric:
            return rgb
        from ssd6d.data.augment import PhotometricAugment

        # Kornia's own draws: the held-out sets stay the scenes they were made as
        self._photometric = self._photometric or PhotometricAugment(chosen_only=False)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**31)))
            image = self._photometric(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0)[0]
        return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)

    def _visible_fraction(self, obj_ids, R, t, masks_full, masks_visib) -> np.ndarray:
        """Visible fraction (N,) of each instance: unoccluded share of its in-image silhouette times the
        share of its projected surface inside the image (the silhouette beyond the border is not rendered)."""
        n = len(obj_ids)
        full = masks_full.reshape(n, -1).sum(1)
        unoccluded = np.divide(masks_visib.reshape(n, -1).sum(1), full, out=np.zeros(n), where=full > 0)
        surface = torch.from_numpy(np.stack([self._surface_points(obj_id) for obj_id in obj_ids]))
        X = transform_points(torch.as_tensor(R, dtype=torch.float64), torch.as_tensor(t, dtype=torch.float64), surface)
        uv = project_points(X, torch.from_numpy(self.K)).numpy()
        inside = ((X[..., 2].numpy() > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < self.config.width)
                  & (uv[..., 1] >= 0) & (uv[..., 1] < self.config.height)).mean(1)
        return unoccluded * inside

    def _surface_points(self, obj_id: int, count: int = 500) -> np.ndarray:
        """Area-uniform surface samples (fixed seed), a better proxy of the silhouette than vertices."""
        if obj_id not in self._surface_samples:
            points, _ = trimesh.sample.sample_surface(self.models[obj_id].mesh, count, seed=0)
            self._surface_samples[obj_id] = np.asarray(points)
        return self._surface_samples[obj_id]

