"""The per-view render bank: every view of the sphere rendered once per object, on the optical axis.

Conventions as in ``ssd6d``: metres, ``x_cam = R @ x_model + t``, OpenCV camera, views are unit vectors
object centre -> camera in the object frame.

Each object is rendered at ``rotation_from_view_inplane(view, 0)`` and ``t = (0, 0, d)`` for every view of
the bank's sphere, every bank distance ``d`` and a few random lightings, into a square ``crop_size`` crop.
Each (object, distance) gets its own intrinsics ``K`` (principal point at the crop centre, the focal length
chosen so the object's bounding sphere just fits), so every crop is filled by its object whatever its size.

Why on the axis: turning the camera about its centre moves the image by the homography ``K R K^-1``
exactly, so an on-axis render warped by ``K_image · R_ray(t) · R_z(in-plane) · diag(s, s, 1) · K_crop^-1``
is the object at ``t`` with the pose ``R_ray(t) R_z R(view)`` (``s = d / |t|``: the distance change is the
only approximation, weak perspective, and ``bank_distances`` bound it). ``ssd6d.data.compose`` does that
warp for whole training batches.

A bank is cached on disk as ``view_bank_<key>.pt``, the key a SHA-256 of the meshes (vertices, faces,
colours) and the configuration, like ``ssd6d.infer.reference_table``.
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from torch import Tensor
from tqdm import tqdm

from ssd6d.geometry.rotation import rotation_from_view_inplane
from ssd6d.geometry.views import view_sphere
from ssd6d.io import CACHE_DIR, atomic_path, cache_file

_CACHE_FORMAT = 2
CROP_MARGIN_PX = 1.5  # the bounding sphere's image stays this far inside the crop


@dataclass(frozen=True)
class ViewBankConfig:
    """What a bank holds: ``view_level`` / ``hemisphere`` (its sphere), ``distances`` (metres, along the
    axis), ``crop_size`` pixels, ``num_lights`` random lightings per object, view and distance (each drawn
    from ``light_seed`` and those indices), each of 1..``max_lights`` directional lights and, with
    ``material_jitter``, its own glossiness (``ssd6d.render.renderer.random_light``)."""

    view_level: int = 2
    hemisphere: bool = True
    distances: tuple[float, ...] = (0.5,)
    crop_size: int = 128
    num_lights: int = 4
    light_seed: int = 0
    max_lights: int = 1
    material_jitter: bool = False

    def __post_init__(self):
        if not self.distances or min(self.distances) <= 0:
            raise ValueError(f"bank distances must be positive metres, got {self.distances}")
        if self.crop_size < 8 or self.num_lights < 1:
            raise ValueError(f"need crop_size >= 8 and num_lights >= 1, got {self.crop_size}, {self.num_lights}")


@dataclass(frozen=True, eq=False)
class ViewBank:
    """On-axis renders of O objects at V views, D distances and L lightings, c x c pixels.

    obj_ids: O ids (index o is ``obj_ids[o]``); views: (V, 3) float64; distances: (D,) float64 metres;
    rgb: (O, V, L, D, 3, c, c) uint8; alpha: (O, V, D, c, c) bool silhouettes (light does not move them);
    K: (O, D, 3, 3) float64 intrinsics of the crops; area: (O, V, D) float silhouette pixels.
    """

    obj_ids: tuple[int, ...]
    views: Tensor
    distances: Tensor
    rgb: Tensor
    alpha: Tensor
    K: Tensor

    @property
    def area(self) -> Tensor:
        return self.alpha.flatten(-2).sum(-1).float()

    def rotations(self) -> Tensor:
        """(V, 3, 3) float64: the on-axis pose of every bank view (in-plane 0)."""
        return rotation_from_view_inplane(self.views, torch.zeros(len(self.views), dtype=torch.float64))

    def nbytes(self) -> int:
        return self.rgb.numel() + self.alpha.numel()


def crop_intrinsics(radius: float, distance: float, crop_size: int) -> np.ndarray:
    """(3, 3) K of a ``crop_size`` square crop whose centre is the optical axis and in which a sphere of
    ``radius`` at ``distance`` (its centre on the axis) fits with ``CROP_MARGIN_PX`` to spare."""
    if distance <= radius:
        raise ValueError(f"bank distance {distance} m is inside the object's bounding sphere ({radius:.3f} m)")
    half_angle_tan = radius / math.sqrt(distance**2 - radius**2)  # tangent of the sphere's angular radius
    focal = (crop_size / 2 - CROP_MARGIN_PX) / half_angle_tan
    centre = (crop_size - 1) / 2  # pixel centres at integers
    return np.array([[focal, 0.0, centre], [0.0, focal, centre], [0.0, 0.0, 1.0]])


def bank_key(meshes: dict[int, trimesh.Trimesh], config: ViewBankConfig) -> str:
    """Hex SHA-256 (32 digits) of the meshes' geometry and colours and the configuration."""
    digest = hashlib.sha256(f"ssd6d-view-bank-v{_CACHE_FORMAT};{sorted(asdict(config).items())}".encode())
    for obj_id in sorted(meshes):
        mesh = meshes[obj_id]
        digest.update(f"obj{obj_id}".encode())
        digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
        colors = getattr(mesh.visual, "vertex_colors", None)
        if colors is not None:
            digest.update(np.ascontiguousarray(colors).tobytes())
    return digest.hexdigest()[:32]


_worker_state: dict = {}


def _init_worker(meshes: dict[int, trimesh.Trimesh], config: ViewBankConfig) -> None:
    from ssd6d.render.renderer import Renderer

    _worker_state.update(
        renderer=Renderer(meshes, config.crop_size, config.crop_size), meshes=meshes, config=config,
        rotations=rotation_from_view_inplane(*_views_and_zeros(config)).numpy(),
    )


def _views_and_zeros(config: ViewBankConfig) -> tuple[Tensor, Tensor]:
    views = view_sphere(config.view_level, config.hemisphere).double()
    return views, torch.zeros(len(views), dtype=torch.float64)


def _render_job(job: tuple[int, int, int, int]) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray]:
    """Views ``v0:v1`` of object ``obj_id`` at distance index ``d``: rgb (n, L, 3, c, c) uint8, alpha (n, c, c)."""
    obj_id, d, v0, v1 = job
    from ssd6d.render.lights import random_light

    renderer, config = _worker_state["renderer"], _worker_state["config"]
    radius = float(np.linalg.norm(_worker_state["meshes"][obj_id].vertices, axis=1).max())
    K_crop = crop_intrinsics(radius, config.distances[d], config.crop_size)
    t = np.array([[0.0, 0.0, config.distances[d]]])
    rgb, alpha = [], []
    for v in range(v0, v1):
        # lights of their own for every (object, view, distance): shading never ties a view to one light
        lights = [random_light(np.random.default_rng([config.light_seed, obj_id, v, d, k]), config.max_lights,
                               config.material_jitter) for k in range(config.num_lights)]
        R = _worker_state["rotations"][v]
        shaded = [renderer.render([obj_id], R[None], t, K_crop, light=light) for light in lights]
        rgb.append(np.stack([np.clip(r.rgb * 255 + 0.5, 0, 255).astype(np.uint8).transpose(2, 0, 1) for r in shaded]))
        alpha.append(shaded[0].masks_visib[0])
    return job, np.stack(rgb), np.stack(alpha)


def render_view_bank(meshes: dict[int, trimesh.Trimesh], config: ViewBankConfig, progress: bool = True,
                     workers: int = 0) -> ViewBank:
    """Render the bank of ``meshes`` ({obj_id: mesh in metres}); see the module docstring. ``workers > 0``
    renders in that many spawn-started processes, each with its own GL context."""
    obj_ids = tuple(sorted(meshes))
    views = _views_and_zeros(config)[0]
    c, O, V, L, D = config.crop_size, len(obj_ids), len(views), config.num_lights, len(config.distances)
    chunk = 8
    jobs = [(obj_id, d, v0, min(v0 + chunk, V)) for obj_id in obj_ids for d in range(D) for v0 in range(0, V, chunk)]
    rgb = torch.zeros(O, V, L, D, 3, c, c, dtype=torch.uint8)
    alpha = torch.zeros(O, V, D, c, c, dtype=torch.bool)
    K = torch.zeros(O, D, 3, 3, dtype=torch.float64)
    for o, obj_id in enumerate(obj_ids):
        radius = float(np.linalg.norm(meshes[obj_id].vertices, axis=1).max())
        for d, distance in enumerate(config.distances):
            K[o, d] = torch.from_numpy(crop_intrinsics(radius, distance, c))
    bar = tqdm(total=O * V * D * L, desc="view bank", unit="render", disable=not progress)

    def store(result) -> None:
        (obj_id, d, v0, v1), job_rgb, job_alpha = result
        o = obj_ids.index(obj_id)
        rgb[o, v0:v1, :, d] = torch.from_numpy(job_rgb)
        alpha[o, v0:v1, d] = torch.from_numpy(job_alpha)
        bar.update((v1 - v0) * L)

    try:
        if workers > 0:  # an executor, not a Pool: a worker that dies raises BrokenProcessPool, never hangs
            with ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), _init_worker,
                                     (meshes, config)) as pool:
                for future in as_completed([pool.submit(_render_job, job) for job in jobs]):
                    store(future.result())
        else:
            _init_worker(meshes, config)
            try:
                for job in jobs:
                    store(_render_job(job))
            finally:
                _worker_state.pop("renderer").close()
    finally:
        bar.close()
    return ViewBank(obj_ids, views, torch.tensor(config.distances, dtype=torch.float64), rgb, alpha, K)


def load_or_render_view_bank(
    meshes: dict[int, trimesh.Trimesh], config: ViewBankConfig, cache_dir: str | Path | None = CACHE_DIR,
    progress: bool = True, workers: int = 0,
) -> ViewBank:
    """The bank of ``meshes`` under ``config``, read from ``cache_dir`` when cached there, else rendered
    (``workers`` processes, see ``render_view_bank``) and written there atomically. ``cache_dir=None``
    always renders."""
    path = cache_file(cache_dir, f"view_bank_{bank_key(meshes, config)}.pt")
    if path is not None and path.is_file():
        payload = torch.load(path, weights_only=True)
        return ViewBank(tuple(payload["obj_ids"]), payload["views"], payload["distances"], payload["rgb"],
                        payload["alpha"], payload["K"])
    bank = render_view_bank(meshes, config, progress, workers)
    if path is not None:
        with atomic_path(path) as tmp:
            torch.save({"obj_ids": list(bank.obj_ids), "views": bank.views, "distances": bank.distances,
                        "rgb": bank.rgb, "alpha": bank.alpha, "K": bank.K}, tmp)
    return bank
