"""The discrete viewpoint sphere and in-plane rotation bins of SSD-6D, and ``ViewConfig``, their settings.

Conventions: a *view* is a unit vector from the object centre to the camera, expressed in the object
frame. The upper hemisphere is ``z >= 0`` with the equator included. Angles are radians.

Views come from a geodesic icosphere: the icosahedron with vertices ``(0, ±1, ±φ)`` and their cyclic
permutations, each edge split at its midpoint and pushed back to the unit sphere, once per level (the
same vertex set as ``trimesh.creation.icosphere``). Level 3 gives 642 vertices, 337 on the upper
hemisphere.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import torch
from torch import Tensor

# Float tolerance for "on the equator": icosphere equator vertices have |z| ~ 1e-17.
EQUATOR_TOLERANCE = 1e-6

# Largest angle from any direction to its nearest view of ``view_sphere(3)``, on the hemisphere and on the
# full sphere alike: 5.4547 deg. Measured as the largest circumradius of the level-3 icosphere triangles
# (their circumcentres are the Voronoi vertices) and confirmed by maximising the nearest-view angle over
# random hemisphere points (5.4547 deg); the equator is no worse than the interior.
LEVEL3_COVERING_RADIUS = math.radians(5.4548)


def _icosahedron() -> tuple[Tensor, Tensor]:
    """Unit icosahedron: vertices (12, 3) float64 and faces (20, 3) long (orientation not needed)."""
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    corners = [(0.0, a, b * phi) for a in (-1.0, 1.0) for b in (-1.0, 1.0)]
    # Cyclic permutations of (0, ±1, ±φ) give the 12 vertices.
    vertices = torch.tensor([c[i:] + c[:i] for i in range(3) for c in corners], dtype=torch.float64)
    # Faces are the vertex triples whose three sides all have the edge length 2.
    triples = torch.tensor(list(itertools.combinations(range(12), 3)))
    dist = torch.cdist(vertices, vertices)
    is_face = (
        (dist[triples[:, 0], triples[:, 1]] - 2.0).abs().lt(1e-9)
        & (dist[triples[:, 1], triples[:, 2]] - 2.0).abs().lt(1e-9)
        & (dist[triples[:, 0], triples[:, 2]] - 2.0).abs().lt(1e-9)
    )
    return vertices / vertices.norm(dim=1, keepdim=True), triples[is_face]


def _subdivide(vertices: Tensor, faces: Tensor) -> tuple[Tensor, Tensor]:
    """Split every triangle into four at its edge midpoints, projected onto the unit sphere."""
    edges = faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2).sort(dim=1).values
    unique_edges, edge_of = torch.unique(edges, dim=0, return_inverse=True)
    midpoints = vertices[unique_edges].mean(dim=1)
    new_vertices = torch.cat([vertices, midpoints / midpoints.norm(dim=1, keepdim=True)])
    ab, bc, ca = (len(vertices) + edge_of.reshape(-1, 3)).unbind(dim=1)
    a, b, c = faces.unbind(dim=1)
    new_faces = torch.cat(
        [torch.stack(f, dim=1) for f in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))]
    )
    return new_vertices, new_faces


def icosphere_vertices(level: int) -> Tensor:
    """Unit vertices of the geodesic icosphere subdivided ``level`` times.

    Returns (N, 3) float32 with N = 10 * 4**level + 2 (level 3: 642). The order is deterministic: the
    12 icosahedron vertices first, then each level's edge midpoints in sorted-edge order.
    """
    if not isinstance(level, int) or level < 0:
        raise ValueError(f"icosphere level must be a non-negative int, got {level!r}")
    vertices, faces = _icosahedron()
    for _ in range(level):
        vertices, faces = _subdivide(vertices, faces)
    return vertices.float()


def view_sphere(level: int = 3, hemisphere: bool = True) -> Tensor:
    """Views of SSD-6D: icosphere vertices, optionally restricted to the upper hemisphere.

    Args:
        level: icosphere subdivision level.
        hemisphere: keep only ``z >= 0`` (equator included, within ``EQUATOR_TOLERANCE``).

    Returns:
        (V, 3) unit vectors object centre -> camera in the object frame, in ``icosphere_vertices`` order
        (level 3: V = 337 on the hemisphere, 642 on the full sphere).
    """
    vertices = icosphere_vertices(level)
    if hemisphere:
        vertices = vertices[vertices[:, 2] >= -EQUATOR_TOLERANCE]
    return vertices


def inplane_angles(min_deg: float = -45.0, max_deg: float = 45.0, step_deg: float = 5.0) -> Tensor:
    """In-plane rotation bins, ``min_deg, min_deg + step_deg, ..., max_deg``, in radians.

    Returns (R,) float32 (R = 19 by default). ``max_deg - min_deg`` must be a whole number of steps.
    """
    if step_deg <= 0 or max_deg < min_deg:
        raise ValueError(f"need step_deg > 0 and max_deg >= min_deg, got {min_deg}, {max_deg}, {step_deg}")
    steps = (max_deg - min_deg) / step_deg
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(
            f"in-plane range [{min_deg}, {max_deg}] is not a whole number of {step_deg} deg steps"
        )
    return torch.deg2rad(torch.linspace(min_deg, max_deg, round(steps) + 1, dtype=torch.float64)).float()


@dataclass(frozen=True)
class ViewConfig:
    """The (view, in-plane) classes a network predicts: the views of ``view_sphere(level, hemisphere)`` and
    the bins ``inplane_angles(inplane_min_deg, inplane_max_deg, inplane_step_deg)`` (degrees).

    The one home of these settings: the ``conf/views/`` group builds it, training data, labels, scene
    sampling and detection take it, and checkpoints keep it as the flat meta keys ``META_KEYS``
    (``view_level``, ``hemisphere``, ``inplane_*_deg``, as every checkpoint has stored them).
    """

    level: int = 3
    hemisphere: bool = True
    inplane_min_deg: float = -45.0
    inplane_max_deg: float = 45.0
    inplane_step_deg: float = 5.0

    META_KEYS = ("view_level", "hemisphere", "inplane_min_deg", "inplane_max_deg", "inplane_step_deg")

    def __post_init__(self):
        if self.level < 0:
            raise ValueError(f"view sphere level must be >= 0, got {self.level}")
        inplane_angles(self.inplane_min_deg, self.inplane_max_deg, self.inplane_step_deg)  # checks the range

    @classmethod
    def of(cls, value: ViewConfig | Mapping | None) -> ViewConfig:
        """Itself, a ``conf/views`` mapping (its keys are the fields), or the default for None."""
        if value is None or isinstance(value, ViewConfig):
            return value or cls()
        return cls(**dict(value))

    @classmethod
    def from_meta(cls, meta: Mapping) -> ViewConfig:
        """The view configuration of a checkpoint's meta dict."""
        level, hemisphere, *inplane = (meta[key] for key in cls.META_KEYS)
        return cls(int(level), bool(hemisphere), *(float(v) for v in inplane))

    def to_meta(self) -> dict:
        """The checkpoint meta entries, ``META_KEYS`` -> values."""
        return dict(zip(self.META_KEYS, asdict(self).values()))

    @property
    def inplane_range_deg(self) -> tuple[float, float]:
        return self.inplane_min_deg, self.inplane_max_deg

    def views(self) -> Tensor:
        """(V, 3) float32 unit view vectors (``view_sphere``)."""
        return view_sphere(self.level, self.hemisphere)

    def inplanes(self) -> Tensor:
        """(R,) float32 in-plane bin angles in radians (``inplane_angles``)."""
        return inplane_angles(self.inplane_min_deg, self.inplane_max_deg, self.inplane_step_deg)
