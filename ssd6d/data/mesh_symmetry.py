"""An object's symmetries found by testing rotations against its mesh, or given by a short spec.

A rotation ``S`` about an axis through the surface centroid ``c`` (every symmetry of a surface fixes its
centroid) is a symmetry when the surface moved by it lies on itself: points sampled on the surface, moved, are
near other samples (the 95th percentile of their nearest-sample distance under ``GEOMETRY_TOLERANCE`` of the
diameter; scipy's cKDTree) and, for a coloured mesh, of the same colour (under ``COLOUR_MISMATCH`` of them differ
by more than ``COLOUR_STEP`` in a channel): a label on one side breaks the shape's symmetry. On the LM-O demo
meshes the glue's 180 deg about z scores 0.018 of the diameter (BOP lists a 178.5 deg one), every rotation
tried of the ape and the duck 0.11 or more.

Candidate axes: the model's x, y, z (CAD models are mostly drawn along them) and the principal axes of the
surface's second moment (an order-2 axis is always one, an order >= 3 axis the one with a distinct moment).
About each one: continuous when every ``CONTINUOUS_TEST_DEG`` rotation is a symmetry, else the orders
``DISCRETE_ORDERS`` (360 / n deg); the found rotations are closed into a group (BOP's
``symmetries_discrete`` lists every element but the identity), accepting a generator only when every element
of the group it makes is a symmetry too. With a continuous axis only a 180 deg flip about a perpendicular
axis is added (a cylinder's): ``ssd6d.geometry.symmetry.symmetry_rotations`` composes the two.

Returned as ``ObjectModel``'s fields: ``symmetries_discrete`` (S, 4, 4) ``T`` with ``x -> R x + t``, ``t = c - R
c`` (metres), and ``symmetries_continuous`` ``({"axis": (3,), "offset": c},)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

GEOMETRY_TOLERANCE = 0.03  # of the diameter: the 95th percentile of the moved samples' distance to the surface
COLOUR_STEP = 0.2          # a colour differs when a channel (in [0, 1]) differs by more than this ...
COLOUR_MISMATCH = 0.1      # ... and a rotation keeps the colours when under this share of the samples differ
CONTINUOUS_TEST_DEG = (25.0, 100.0)  # not multiples of 360 / n for n <= 10: only a continuous symmetry keeps both
DISCRETE_ORDERS = (2, 3, 4, 5, 6, 8)
SURFACE_SAMPLES = 20_000   # the tree's samples (their spacing, ~1 % of the diameter, is the measure's floor) ...
QUERY_SAMPLES = 2_000      # ... and the independent ones moved onto them
MAX_GROUP = 48             # the cube's full group; more is an inconsistent set of generators
SPEC_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Symmetries:
    """``discrete``: (S, 4, 4) metres, the identity left out; ``continuous``: at most one ``{"axis", "offset"}``."""

    discrete: np.ndarray
    continuous: tuple[dict, ...]

    def describe(self) -> str:
        """A line for people: 'none', 'continuous about z; 2-fold about x', '2-fold about x; 2-fold about y; ...'."""
        parts = [f"continuous about {_axis_name(s['axis'])}" for s in self.continuous]
        orders: dict[tuple, int] = {}  # rotations about each axis (either sign), the identity counted once
        for T in self.discrete:
            rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
            axis = rotvec / np.linalg.norm(rotvec)
            axis = tuple(np.round(axis if axis[np.argmax(np.abs(axis))] > 0 else -axis, 3))
            orders[axis] = orders.get(axis, 1) + 1
        parts += [f"{n}-fold about {_axis_name(axis)}" for axis, n in orders.items()]
        return "; ".join(parts) or "none"


NO_SYMMETRY = Symmetries(np.zeros((0, 4, 4)), ())


def _axis_name(axis) -> str:
    """'x', 'y', 'z' for the model's axes (either sign), else the rounded direction."""
    axis = np.asarray(axis, float)
    for name, direction in SPEC_AXES.items():
        if abs(axis @ direction) > 0.999:
            return name
    return "(" + ", ".join(f"{x:.3g}" if abs(x) > 5e-4 else "0" for x in axis) + ")"


class SymmetryTester:
    """Tells whether rotations about axes through a mesh's surface centroid map it onto itself (module
    docstring). ``mesh``: metres; vertex colours, when it has them, take part."""

    def __init__(self, mesh: trimesh.Trimesh, diameter: float, seed: int = 0):
        self.centroid, moment = surface_moments(mesh)
        self.principal_axes = np.linalg.eigh(moment)[1].T  # (3, 3), one axis a row
        self.diameter = diameter
        points, colours = surface_samples(mesh, SURFACE_SAMPLES, seed)
        self.queries, self.query_colours = surface_samples(mesh, QUERY_SAMPLES, seed + 1)
        self.tree, self.colours = cKDTree(points), colours

    def error(self, R: np.ndarray) -> float:
        """How far R (3, 3) about the centroid is from a symmetry: the larger of the geometric error over its
        tolerance and the colour mismatch over its tolerance; a symmetry scores under 1."""
        moved = (self.queries - self.centroid) @ R.T + self.centroid
        distance, nearest = self.tree.query(moved)
        score = np.percentile(distance, 95) / self.diameter / GEOMETRY_TOLERANCE
        if self.colours is not None:
            differs = np.abs(self.query_colours - self.colours[nearest]).max(axis=1) > COLOUR_STEP
            score = max(score, differs.mean() / COLOUR_MISMATCH)
        return float(score)

    def is_symmetry(self, R: np.ndarray) -> bool:
        return self.error(R) < 1.0

    def candidate_axes(self) -> np.ndarray:
        """(A, 3) unit axes: the model's x, y, z, then the principal axes not within 2.5 deg of one before."""
        axes: list[np.ndarray] = []
        for axis in np.concatenate([np.eye(3), self.principal_axes]):
            if all(abs(axis @ kept) < 0.999 for kept in axes):
                axes.append(axis / np.linalg.norm(axis))
        return np.array(axes)


def surface_moments(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """The area-weighted centroid (3,) and second central moment (3, 3) of a mesh's surface, exact per
    triangle: E[x x^T] over a triangle (a, b, c) is (a a^T + b b^T + c c^T + s s^T) / 12 with s = a + b + c."""
    triangles, areas = mesh.triangles, mesh.area_faces
    sums = triangles.sum(axis=1)
    total = areas.sum()
    centroid = (areas[:, None] * sums).sum(0) / (3 * total)
    second = np.einsum("f,fvi,fvj->ij", areas, triangles, triangles) + np.einsum("f,fi,fj->ij", areas, sums, sums)
    return centroid, second / (12 * total) - np.outer(centroid, centroid)


def surface_samples(mesh: trimesh.Trimesh, count: int, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """``count`` points (count, 3) uniform on the surface and their colours (count, 3) in [0, 1],
    interpolated from the vertex colours (None for a mesh without colours)."""
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    if mesh.visual.kind != "vertex":
        return points, None
    barycentric = trimesh.triangles.points_to_barycentric(mesh.triangles[faces], points)
    corner_colours = np.asarray(mesh.visual.vertex_colors, float)[mesh.faces[faces], :3] / 255.0
    return points, np.einsum("nk,nkc->nc", barycentric, corner_colours)


def rotation_about(axis, degrees: float) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(degrees)).as_matrix()


def transform_about(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(4, 4): the rotation R (3, 3) about the point ``centre`` (3,), ``x -> R x + centre - R centre``."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre - R @ centre
    return np.where(np.abs(T) < 1e-12, 0.0, T)  # no 1e-16 in the files


def closed_group(generators: list[np.ndarray]) -> list[np.ndarray]:
    """Every product of the rotations (3, 3) ``generators``, the identity first; ValueError past MAX_GROUP."""
    group = [np.eye(3)]
    frontier = list(generators)
    while frontier:
        R = frontier.pop()
        if any(np.abs(R - G).max() < 1e-6 for G in group):
            continue
        if len(group) == MAX_GROUP:
            raise ValueError(f"the rotations generate more than {MAX_GROUP} elements: not a finite symmetry group")
        group.append(R)
        frontier += [R @ G for G in group] + [G @ R for G in group]
    return group


def _grown_group(tester: SymmetryTester, group_generators: list[np.ndarray], candidates: list[np.ndarray],
                 max_added: int | None = None) -> list[np.ndarray]:
    """``group_generators`` plus each of ``candidates`` (best first) whose group with them is all symmetries."""
    kept = list(group_generators)
    for R in sorted(candidates, key=tester.error):
        if max_added is not None and len(kept) - len(group_generators) == max_added:
            break
        try:
            group = closed_group(kept + [R])
        except ValueError:
            continue
        if all(tester.is_symmetry(G) for G in group[1:]):
            kept.append(R)
    return kept


def detect_symmetries(mesh: trimesh.Trimesh, diameter: float, seed: int = 0) -> Symmetries:
    """The symmetries of ``mesh`` (metres, vertex colours count), tested as the module docstring says."""
    tester = SymmetryTester(mesh, diameter, seed)
    axes = tester.candidate_axes()
    continuous = [a for a in axes if all(tester.is_symmetry(rotation_about(a, d)) for d in CONTINUOUS_TEST_DEG)]
    if continuous:
        axis = min(continuous, key=lambda a: max(tester.error(rotation_about(a, d)) for d in CONTINUOUS_TEST_DEG))
        flips = [rotation_about(a, 180.0) for a in axes if abs(a @ axis) < 0.01]
        flip = _grown_group(tester, [], [R for R in flips if tester.is_symmetry(R)], max_added=1)
        return _symmetries(tester.centroid, flip, axis)
    found = [rotation_about(a, 360.0 / n) for a in axes for n in DISCRETE_ORDERS]
    generators = _grown_group(tester, [], [R for R in found if tester.is_symmetry(R)])
    return _symmetries(tester.centroid, closed_group(generators)[1:] if generators else [], None)


def _symmetries(centre: np.ndarray, rotations: list[np.ndarray], continuous_axis) -> Symmetries:
    discrete = np.array([transform_about(R, centre) for R in rotations]).reshape(-1, 4, 4)
    continuous = () if continuous_axis is None else (
        {"axis": np.asarray(continuous_axis, float), "offset": np.array(centre, float)},)
    return Symmetries(discrete, continuous)


def symmetries_from_spec(spec: str, mesh: trimesh.Trimesh) -> Symmetries:
    """The symmetries a ``symmetry=`` setting names, about axes through the surface centroid: comma-separated
    ``<axis>:<order>`` with axis x, y or z (the model's) and order n >= 2 (360 / n deg) or ``inf``
    (continuous; at most one), e.g. ``z:2`` (180 deg about z), ``z:inf,x:2`` (a cylinder's). The discrete ones
    are closed into their group. ValueError naming the part that is not of that form."""
    generators, continuous = [], []
    for part in (p.strip() for p in spec.split(",")):
        axis, _, order = part.partition(":")
        if axis not in SPEC_AXES or not (order == "inf" or (order.isdigit() and int(order) >= 2)):
            raise ValueError(f"symmetry={spec}: {part!r} is not <axis>:<order> with axis x, y or z and order an "
                             "integer >= 2 or inf (e.g. z:2, z:inf,x:2); or give symmetry=none or auto")
        if order == "inf":
            continuous.append(np.array(SPEC_AXES[axis]))
        else:
            generators.append(rotation_about(SPEC_AXES[axis], 360.0 / int(order)))
    if len(continuous) > 1:
        raise ValueError(f"symmetry={spec}: at most one continuous axis (BOP's and the labels' limit)")
    rotations = closed_group(generators)[1:] if generators else []
    return _symmetries(surface_moments(mesh)[0], rotations, continuous[0] if continuous else None)
