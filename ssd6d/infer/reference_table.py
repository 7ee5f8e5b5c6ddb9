"""Precomputed per-mesh reference boxes for every (view, in-plane) pair, cached on disk.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera. The table holds, for each pair
``(i, j)`` of ``views`` (V, 3) and ``inplanes`` (R,), the rotation ``rotation_from_view_inplane`` and the
``ssd6d.geometry.box_translation.reference_boxes`` entry of the mesh under it at ``z_ref`` (normalised
camera coordinates, so independent of K). ``translation_from_box`` turns a detected box into a
translation with these entries.

Building costs V * R projections of the mesh (337 * 19 at level 3); the result is cached as a ``.pt``
file named by a SHA-256 of the vertex bytes and the configuration (views, in-plane angles, z_ref), so a
different mesh or configuration never reads a stale table. Only the convex hull's vertices are projected:
a pinhole projection maps the convex hull of the mesh onto the convex hull of its image, so the tight
box is the same.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import ConvexHull, QhullError
from torch import Tensor

from ssd6d.geometry.box_translation import reference_boxes
from ssd6d.geometry.rotation import rotation_from_view_inplane
from ssd6d.io import CACHE_DIR, atomic_path, cache_file

# Bump when the stored content or its computation changes, so old cache files are not read.
_CACHE_FORMAT = 2


@dataclass(frozen=True, eq=False)
class ReferenceTable:
    """Reference entries of one mesh.

    views: (V, 3) and inplanes: (R,) the configuration; rotations: (V, R, 3, 3) float64 cam_R_m2c;
    diag: (V, R) normalised box diagonal at ``z_ref``; centre_offset: (V, R, 2) (projected origin - box
    centre) / diag.
    """

    views: Tensor
    inplanes: Tensor
    z_ref: float
    rotations: Tensor
    diag: Tensor
    centre_offset: Tensor
    hull_vertices: Tensor

    @classmethod
    def build(
        cls,
        vertices: Tensor | np.ndarray,
        views: Tensor,
        inplanes: Tensor,
        z_ref: float = 0.5,
        cache_dir: str | Path | None = CACHE_DIR,
    ) -> ReferenceTable:
        """The table of mesh ``vertices`` (N, 3) metres, read from ``cache_dir`` when it was built before
        (``cache_dir=None``: no cache). Raises ValueError for malformed inputs."""
        vertices = torch.as_tensor(np.asarray(vertices, dtype=np.float64))
        _check_configuration(vertices, views, inplanes)
        views, inplanes = views.double(), inplanes.double()
        path = cache_file(cache_dir, f"reference_table_{table_key(vertices, views, inplanes, z_ref)}.pt")
        if path is not None and path.is_file():
            return cls._load(path)
        rotations = rotation_from_view_inplane(views[:, None, :], inplanes[None, :])  # (V, R, 3, 3)
        hull = _hull_vertices(vertices)
        ref = reference_boxes(hull, rotations.reshape(-1, 3, 3), z_ref)
        table = cls(
            views,
            inplanes,
            float(z_ref),
            rotations,
            ref.diag.reshape(len(views), len(inplanes)),
            ref.centre_offset.reshape(len(views), len(inplanes), 2),
            hull,
        )
        if path is not None:
            table._save(path)
        return table

    def _save(self, path: Path) -> None:
        with atomic_path(path) as tmp:  # a concurrent reader sees the old file or the complete new one
            torch.save({name: getattr(self, name) for name in _FIELDS}, tmp)

    @classmethod
    def _load(cls, path: Path) -> ReferenceTable:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
            table = cls(**{name: data[name] for name in _FIELDS})
        except (KeyError, TypeError, RuntimeError, EOFError, pickle.UnpicklingError) as err:
            raise ValueError(
                f"{path}: not a reference table cache file ({err}); delete it to rebuild"
            ) from err
        V, R = len(table.views), len(table.inplanes)
        if (
            table.rotations.shape != (V, R, 3, 3)
            or table.diag.shape != (V, R)
            or table.centre_offset.shape != (V, R, 2)
        ):
            raise ValueError(f"{path}: reference table has inconsistent shapes; delete it to rebuild")
        return table


_FIELDS = ("views", "inplanes", "z_ref", "rotations", "diag", "centre_offset", "hull_vertices")


def _check_configuration(vertices: Tensor, views: Tensor, inplanes: Tensor) -> None:
    if vertices.dim() != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (N, 3) with N >= 1, got {tuple(vertices.shape)}")
    if views.dim() != 2 or views.shape[1] != 3 or len(views) == 0:
        raise ValueError(f"views must have shape (V, 3) with V >= 1, got {tuple(views.shape)}")
    if inplanes.dim() != 1 or len(inplanes) == 0:
        raise ValueError(f"inplanes must have shape (R,) with R >= 1, got {tuple(inplanes.shape)}")


def table_key(vertices: Tensor, views: Tensor, inplanes: Tensor, z_ref: float) -> str:
    """Hex SHA-256 (first 32 digits) of the float64 bytes of vertices, views and in-plane angles, z_ref and
    the cache format."""
    digest = hashlib.sha256(f"ssd6d-reference-table-v{_CACHE_FORMAT};z_ref={float(z_ref)!r};".encode())
    for array in (vertices, views, inplanes):
        digest.update(str(tuple(array.shape)).encode())
        digest.update(array.detach().cpu().double().contiguous().numpy().tobytes())
    return digest.hexdigest()[:32]


def _hull_vertices(vertices: Tensor) -> Tensor:
    """Vertices of the convex hull (same reference boxes, far fewer points)."""
    try:
        return vertices[torch.from_numpy(ConvexHull(vertices.numpy()).vertices)]
    except QhullError:  # flat or degenerate point set: no 3D hull, project every vertex
        return vertices
