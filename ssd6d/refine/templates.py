"""Per-view templates of each object: what refinement and verification need of a hypothesis, without
rendering it.

Which surface points of an object form its silhouette contour, and which are visible, depend on where the
camera is seen from the object: on the direction ``d = -R^T t / |t|`` (model frame). They do not depend on
the in-plane rotation, and on the distance only through the perspective, at second order (the contour is
where the projected outline is stationary). So each mesh is rendered once per direction of a full icosphere
(level 3: 642 directions, every direction within ~5 deg of one), centred in a square crop, and keeps in the
model frame:

- ``contour``: M silhouette points at the sub-pixel edge, each with a ``tip`` one template pixel along the
  outward normal at the same depth (so that the 2D normal re-projects under any pose);
- ``surface``: S visible surface points with their normals;
- ``interior``: up to I points on edges inside the silhouette, kept ``interior_margin`` template pixels clear
  of it: where the object's own colours change and where its shading under a light from the camera does
  (creases, and the parts it hides of itself), each with a ``tip`` one template pixel along the edge's 2D
  normal at the same depth, like the contour's. A real photo shows most of these edges too; two poses with
  the same outline (an object seen from the front and from the back) mostly do not share them.

A hypothesis uses the template of the direction nearest to its own; refinement re-selects it every round,
which is the "re-render when the contour changes" rule at the cost of a dot product. Building renders
``V`` depth-only crops per mesh (cheap) and is cached on disk, named by a SHA-256 of the mesh and the
settings, like ``ssd6d.infer.reference_table``.

Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera; see ``hypotheses``.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from torch import Tensor

from ssd6d.geometry.camera import backproject_points
from ssd6d.geometry.rotation import lookat_rotation
from ssd6d.geometry.views import view_sphere
from ssd6d.io import CACHE_DIR, cache_file, write_atomic
from ssd6d.refine.edges import image_edges, sample_edge_map
from ssd6d.refine.hypotheses import HypothesisRenders, render_hypotheses
from ssd6d.refine.silhouette import contour_samples, lift_to_model, sample_pixels, with_small_holes_filled
from ssd6d.render.lights import LightSpec

_CACHE_FORMAT = 2  # bump when the stored content or its computation changes
_ADDED_SINCE_FORMAT = {"fill_holes": 0.0}  # keyed only when not at these defaults: older caches stay valid
_CHUNK = 64  # views per batch of contour and normal computations while building


@dataclass(frozen=True)
class TemplateConfig:
    """How templates are made. view_level: icosphere level of the directions (full sphere). size: side of
    the square crop, pixels; the object's diameter spans ``fill`` of it. contour_points, surface_points:
    samples kept per direction. max_depth_jump: metres; a surface sample whose 4-neighbours' depths differ more
    straddles an occlusion boundary and is not kept (its normal is unreliable).
    interior_points: edge samples inside the silhouette per direction (0: none), on the render shaded by
    ``LightSpec()``'s light (with ``interior_albedo``, lit by ambient light alone: the object's own colours,
    without the shading edges that depend on the light), where the edge magnitude (``edges.image_edges`` at
    ``interior_sigma`` template pixels: the object spans more pixels here than in most scenes, so detail finer
    than a scene shows is smoothed away) is a maximum across the edge and at least ``interior_min_magnitude``,
    at least ``interior_margin`` pixels inside the outline. fill_holes: the contour leaves out the rims of
    holes in the silhouette (background seen through the mesh) smaller than this share of its area (0: keeps
    every rim): a reconstructed mesh can be open where the object's slot or recess is closed and dark."""

    view_level: int = 3
    size: int = 192
    fill: float = 0.8
    contour_points: int = 200
    surface_points: int = 400
    max_depth_jump: float = 0.01
    seed: int = 0
    interior_points: int = 0
    interior_min_magnitude: float = 0.02
    interior_margin: int = 3
    interior_sigma: float = 1.0
    interior_albedo: bool = False
    fill_holes: float = 0.0

    def __post_init__(self):
        if self.view_level < 0 or self.size < 16 or not 0 < self.fill <= 1:
            raise ValueError(f"need view_level >= 0, size >= 16 and 0 < fill <= 1, got {self}")
        if min(self.contour_points, self.surface_points) < 1:
            raise ValueError(f"contour_points and surface_points must be >= 1, got {self}")
        positive = min(self.interior_min_magnitude, self.interior_sigma) > 0
        if self.interior_points < 0 or self.interior_margin < 1 or not positive:
            raise ValueError(f"need interior_points >= 0, interior_margin >= 1, interior_min_magnitude > 0 "
                             f"and interior_sigma > 0, got {self}")
        if not 0 <= self.fill_holes <= 1:
            raise ValueError(f"need 0 <= fill_holes <= 1, got {self.fill_holes}")


@dataclass(frozen=True, eq=False)
class ObjectTemplates:
    """Templates of one mesh (float32, model frame, metres).

    directions: (V, 3) unit directions from the object to the camera. contour, tips: (V, M, 3);
    contour_valid: (V, M) bool. surface, normals: (V, S, 3) (unit normals, sign arbitrary);
    surface_valid: (V, S) bool (False for padding where a view shows fewer pixels). interior, interior_tips:
    (V, I, 3); interior_valid: (V, I) bool.
    """

    directions: Tensor
    contour: Tensor
    tips: Tensor
    contour_valid: Tensor
    surface: Tensor
    normals: Tensor
    surface_valid: Tensor
    interior: Tensor
    interior_tips: Tensor
    interior_valid: Tensor

    def nearest(self, R: Tensor, t: Tensor) -> Tensor:
        """Index (N,) of the template direction nearest to each pose's ``-R^T t`` (R (N, 3, 3), t (N, 3))."""
        camera = -(R.transpose(1, 2) @ t[..., None])[..., 0]
        return (camera.float() @ self.directions.T).argmax(1)

    def save(self, path: Path) -> None:
        buffer = io.BytesIO()
        torch.save({f.name: getattr(self, f.name) for f in fields(self)}, buffer)
        write_atomic(path, buffer.getvalue())

    @classmethod
    def load(cls, path: Path) -> ObjectTemplates:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
            return cls(**{f.name: data[f.name] for f in fields(cls)})
        except (KeyError, TypeError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
            raise ValueError(f"{path}: not a template cache file ({err}); delete it to rebuild") from err


class Templates:
    """The templates of every object, and their per-hypothesis lookups (all hypotheses of a call at once)."""

    def __init__(self, objects: Mapping[int, ObjectTemplates], config: TemplateConfig):
        self.objects, self.config = dict(objects), config

    @classmethod
    def build(
        cls,
        meshes: Mapping[int, trimesh.Trimesh],
        config: TemplateConfig = TemplateConfig(),
        cache_dir: str | Path | None = CACHE_DIR,
    ) -> Templates:
        """Templates of ``meshes`` ({obj_id: mesh}, metres), read from ``cache_dir`` where built before
        (None: no cache). Rendering happens only for meshes not in the cache."""
        objects, missing = {}, {}
        for obj_id, mesh in meshes.items():
            path = cache_file(cache_dir, f"templates_{template_key(mesh, config)}.pt")
            if path is not None and path.is_file():
                objects[obj_id] = ObjectTemplates.load(path)
            else:
                missing[obj_id] = (mesh, path)
        if missing:
            from tqdm import tqdm

            from ssd6d.render.renderer import Renderer

            with Renderer({i: mesh for i, (mesh, _) in missing.items()}, config.size, config.size) as renderer:
                for obj_id, (mesh, path) in tqdm(missing.items(), desc="refinement templates", unit="object",
                                                 disable=len(missing) < 2):
                    objects[obj_id] = render_templates(renderer, obj_id, mesh, config)
                    if path is not None:
                        objects[obj_id].save(path)
        return cls(objects, config)

    def __contains__(self, obj_id: int) -> bool:
        return obj_id in self.objects

    def _gather(self, obj_ids: Sequence[int], R: Tensor, t: Tensor, names: tuple[str, ...]) -> list[Tensor]:
        """The ``names`` fields of each hypothesis's nearest template, float64 (bool stays bool)."""
        obj_ids = torch.as_tensor(list(obj_ids), dtype=torch.long)
        missing = sorted(set(obj_ids.tolist()) - set(self.objects))
        if missing:
            raise KeyError(f"no templates for object {missing[0]} (have {sorted(self.objects)})")
        first = next(iter(self.objects.values()))
        out = [torch.zeros((len(obj_ids), *getattr(first, n).shape[1:]), dtype=getattr(first, n).dtype) for n in names]
        for obj_id in obj_ids.unique().tolist():
            rows = (obj_ids == obj_id).nonzero()[:, 0]
            templates = self.objects[obj_id]
            index = templates.nearest(R[rows], t[rows])
            for target, name in zip(out, names):
                target[rows] = getattr(templates, name)[index]
        return [x.double() if x.is_floating_point() else x for x in out]

    def contour(self, obj_ids: Sequence[int], R: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Contour points X (N, M, 3), tips (N, M, 3) (model frame) and valid (N, M) of each hypothesis."""
        return tuple(self._gather(obj_ids, R, t, ("contour", "tips", "contour_valid")))

    def surface(self, obj_ids: Sequence[int], R: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Visible surface points (N, S, 3), their normals (N, S, 3) (model frame) and valid (N, S)."""
        return tuple(self._gather(obj_ids, R, t, ("surface", "normals", "surface_valid")))

    def interior(self, obj_ids: Sequence[int], R: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Interior edge points X (N, I, 3), tips (N, I, 3) (model frame) and valid (N, I) of each
        hypothesis."""
        return tuple(self._gather(obj_ids, R, t, ("interior", "interior_tips", "interior_valid")))


def template_camera(mesh: trimesh.Trimesh, config: TemplateConfig) -> tuple[float, np.ndarray]:
    """Distance (metres) and K (3, 3) of the template renders: the camera at twice the object's extent (at
    least 0.5 m, a typical working distance), the focal length making its diameter span ``fill``."""
    vertices = np.asarray(mesh.vertices)
    radius = float(np.linalg.norm(vertices, axis=1).max())  # about the model origin, which the camera faces
    distance = max(0.5, 4.0 * radius)
    focal = config.fill * config.size * distance / (2.0 * radius)
    centre = (config.size - 1) / 2.0
    return distance, np.array([[focal, 0.0, centre], [0.0, focal, centre], [0.0, 0.0, 1.0]])


def render_templates(renderer, obj_id: int, mesh: trimesh.Trimesh, config: TemplateConfig) -> ObjectTemplates:
    """Render object ``obj_id`` of ``renderer`` (``config.size`` square) from every direction; see the module."""
    directions = view_sphere(config.view_level, hemisphere=False).double()
    distance, K_np = template_camera(mesh, config)
    K = torch.from_numpy(K_np)
    generator = torch.Generator().manual_seed(config.seed)
    parts: dict[str, list[Tensor]] = {f.name: [] for f in fields(ObjectTemplates) if f.name != "directions"}
    for start in range(0, len(directions), _CHUNK):
        R = lookat_rotation(directions[start : start + _CHUNK])
        t = torch.tensor([0.0, 0.0, distance], dtype=torch.float64).expand(len(R), 3)
        renders = render_hypotheses(renderer, [obj_id] * len(R), R, t, K)
        outlines = HypothesisRenders(with_small_holes_filled(renders.masks, config.fill_holes), renders.depth)
        X, tips, valid = contour_samples(outlines, K, R, t, config.contour_points, generator)
        points, normals, surface_valid = surface_samples(renders.depth, K, config, generator)
        inner, inner_tips, inner_valid = interior_edge_samples(renderer, obj_id, renders, K, R, t, config,
                                                               generator)
        for name, value in (("contour", X), ("tips", tips), ("contour_valid", valid),
                            ("surface", lift_to_model(*points, K, R, t)), ("normals", normals @ R),
                            ("surface_valid", surface_valid), ("interior", inner),
                            ("interior_tips", inner_tips), ("interior_valid", inner_valid)):
            parts[name].append(value.float() if value.is_floating_point() else value)
    return ObjectTemplates(directions.float(), **{name: torch.cat(values) for name, values in parts.items()})


def surface_samples(depth: Tensor, K: Tensor, config: TemplateConfig, generator: torch.Generator):
    """Up to ``config.surface_points`` visible surface pixels of each depth render (N, H, W), with camera-frame
    normals from central differences of the back-projected 4-neighbours (computed at the samples only).
    Returns (uv (N, S, 2), depth (N, S)) for ``lift_to_model``, normals (N, S, 3) and valid (N, S)."""
    n, height, width = depth.shape
    padded = torch.nn.functional.pad(depth, (1, 1, 1, 1))  # outside the image: no depth
    shifts = torch.tensor([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]])  # (dv, du): centre, up, down, left, right
    neighbours = torch.stack([padded[:, 1 + dv : 1 + dv + height, 1 + du : 1 + du + width] for dv, du in shifts], 1)
    spread = neighbours.amax(1) - neighbours.amin(1)
    eligible = (neighbours > 0).all(1) & (spread < config.max_depth_jump)
    uv, index, valid = sample_pixels(eligible, config.surface_points, generator)
    at_samples = neighbours.reshape(n, len(shifts), -1).gather(2, index[:, None].expand(n, len(shifts), -1))
    at_samples = torch.where(valid[:, None], at_samples.double(), 1.0)  # (N, 5, S); padding: a flat plane
    neighbour_uv = (uv[:, None] + shifts.flip(-1)[None, :, None].double()).reshape(n, -1, 2)  # (du, dv) order
    points = backproject_points(neighbour_uv, at_samples.reshape(n, -1), K).reshape(n, len(shifts), -1, 3)
    tangent_v = points[:, 2] - points[:, 1]  # (N, S, 3): down minus up
    tangent_u = points[:, 4] - points[:, 3]  # right minus left
    normals = torch.nn.functional.normalize(torch.linalg.cross(tangent_u, tangent_v, dim=-1), dim=-1)
    return (uv, at_samples[:, 0]), normals, valid


def interior_edge_samples(
    renderer, obj_id: int, renders, K: Tensor, R: Tensor, t: Tensor, config: TemplateConfig,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor, Tensor]:
    """Up to ``config.interior_points`` edge pixels inside each silhouette of ``renders`` (the poses R, t),
    found on shaded renders of them (see ``TemplateConfig``) and lifted onto the model surface as
    ``silhouette.contour_samples`` does its points: X (N, I, 3), tips (N, I, 3) one pixel along the edge's
    normal at the same depth, valid (N, I) bool. With ``interior_points`` 0 nothing is rendered (I = 0)."""
    n, height, width = renders.masks.shape
    if config.interior_points == 0:
        none = torch.zeros(n, 0, 3, dtype=torch.float64)
        return none, none, torch.zeros(n, 0, dtype=torch.bool)
    light = LightSpec(ambient=1.0, intensity=0.0) if config.interior_albedo else LightSpec()
    shaded = [renderer.render([obj_id], R[i : i + 1], t[i : i + 1], K, light).rgb for i in range(n)]
    margin = config.interior_margin
    outside = (~renders.masks)[:, None].float()
    near_outline = F.max_pool2d(outside, 2 * margin + 1, stride=1, padding=margin)[:, 0]
    grid = torch.stack(torch.meshgrid(torch.arange(width), torch.arange(height), indexing="xy"), -1).double()
    magnitude, direction, ridge = [], [], []
    for image in shaded:  # offline, once per view
        edges = image_edges(torch.from_numpy(image).permute(2, 0, 1), config.interior_sigma)
        across = edges.direction.permute(1, 2, 0).double()
        ahead, _ = sample_edge_map(edges, grid + across)
        behind, _ = sample_edge_map(edges, grid - across)
        magnitude.append(edges.magnitude)
        direction.append(across)
        ridge.append((edges.magnitude >= ahead) & (edges.magnitude >= behind))
    magnitude, direction, ridge = torch.stack(magnitude), torch.stack(direction), torch.stack(ridge)
    eligible = renders.masks & (near_outline == 0) & ridge & (magnitude >= config.interior_min_magnitude)
    uv, index, valid = sample_pixels(eligible, config.interior_points, generator)
    normal = direction.reshape(n, -1, 2).gather(1, index[..., None].expand(-1, -1, 2))
    depth = renders.depth.reshape(n, -1).gather(1, index).double()
    valid &= depth > 0
    depth = torch.where(valid, depth, 1.0)  # padding gets a finite, unused point
    return lift_to_model(uv, depth, K, R, t), lift_to_model(uv + normal, depth, K, R, t), valid


def template_key(mesh: trimesh.Trimesh, config: TemplateConfig) -> str:
    """Hex SHA-256 (first 32 digits) of the mesh's vertices and faces, the settings and the cache format."""
    settings = {k: v for k, v in asdict(config).items()
                if k not in _ADDED_SINCE_FORMAT or v != _ADDED_SINCE_FORMAT[k]}
    digest = hashlib.sha256(f"ssd6d-templates-v{_CACHE_FORMAT};{sorted(settings.items())!r};".encode())
    for array in (np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)):
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:32]
