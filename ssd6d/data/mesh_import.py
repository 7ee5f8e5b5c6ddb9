"""Meshes from the files people have (OBJ, PLY, STL, GLB/glTF, OFF, ... through trimesh) as BOP object models.

``import_mesh`` reads one file into a mesh in metres, centred on its bounding box, with vertex colours: a
PLY's or OBJ's vertex colours as they are, face colours on vertices of their own (so that they stay sharp), a
texture baked to vertex colours (a coarse mesh is subdivided first, so that the texture's detail survives).
The file's units are guessed from its size (``guess_units``) unless given; what the mesh lacks (colours, a
closed surface) comes back as warnings that say what it costs. ``add_mesh_files`` turns files into the next
object ids of a BOP models folder, with symmetries found (``ssd6d.data.mesh_symmetry``) or given, and their
names (the file names) in ``models/names.json`` (``ssd6d.data.bop.models``). ``python -m ssd6d.objects add``
runs it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from ssd6d.data.bop import (
    ObjectModel,
    load_models_info,
    object_model_from_mesh,
    read_object_names,
    write_models,
)
from ssd6d.data.mesh_symmetry import NO_SYMMETRY, Symmetries, detect_symmetries, symmetries_from_spec

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}  # metres per unit
METRES_BELOW = 2.0          # a largest extent under 2 units is metres (an object up to 2 m; a 0.2-unit mug) ...
MILLIMETRES_UP_TO = 2000.0  # ... up to 2000 millimetres (2 mm .. 2 m; a 200-unit mug); beyond, units= must say
PLAUSIBLE_EXTENT_M = (0.001, 100.0)  # what BOP's models_info reader accepts (ssd6d.data.bop.models)
TEXTURE_SAMPLES_PER_SIDE = 64   # a textured mesh is subdivided until its edges are under 1/64 of its extent ...
TEXTURE_MAX_FACES = 40_000      # ... or it has this many faces (checkpoints keep 50 000 whole)
GREY = (128, 128, 128, 255)     # the colour of the uncoloured parts of a mesh whose other parts have colours


@dataclass
class ImportedMesh:
    """One file's mesh: ``mesh`` in metres, centred on its box (``offset``: metres its origin moved), vertex
    colours unless ``colours`` is "none"; ``units`` of the file ("m", "cm", "mm", "in"), ``units_guessed``
    whether from the size; ``extent``: its largest side in file units; ``warnings``: what it lacks and costs."""

    path: Path
    mesh: trimesh.Trimesh
    units: str
    units_guessed: bool
    extent: float
    offset: np.ndarray
    colours: str
    warnings: list[str] = field(default_factory=list)


def guess_units(extent: float, path) -> str:
    """The units of a mesh whose largest side is ``extent`` (module constants); ValueError beyond them."""
    if extent < METRES_BELOW:
        return "m"
    if extent <= MILLIMETRES_UP_TO:
        return "mm"
    raise ValueError(f"{path}: its largest side is {extent:.6g} units, {extent / 1000:.3g} m even in millimetres: "
                     f"too large for an object to detect; give units=m|cm|mm|in (metres below {METRES_BELOW:g} units and "
                     f"millimetres up to {MILLIMETRES_UP_TO:g} are guessed)")


def import_mesh(path: str | Path, units: str | None = None) -> ImportedMesh:
    """Read ``path`` (module docstring); ``units``: "m", "cm", "mm" or "in", None = guessed from the size."""
    path = Path(path)
    if units is not None and units not in UNITS:
        raise ValueError(f"units={units}: expected one of {', '.join(UNITS)}")
    mesh, colours = read_coloured_mesh(path)
    extent = float(mesh.extents.max())
    guessed = units is None
    units = guess_units(extent, path) if guessed else units
    mesh.apply_scale(UNITS[units])
    low, high = PLAUSIBLE_EXTENT_M
    if not low <= extent * UNITS[units] <= high:
        raise ValueError(f"{path}: {extent:.6g} {units} across is not an object's size ({low:g} .. {high:g} m): "
                         "wrong units=?")
    offset = -mesh.bounds.mean(axis=0)
    mesh.apply_translation(offset)
    imported = ImportedMesh(path, mesh, units, guessed, extent, offset, colours)
    if colours == "none":
        imported.warnings.append("no colours: it renders a uniform grey, so the network learns its shape only "
                                 "and tells it from other grey shapes by outline alone; a coloured PLY or a "
                                 "textured OBJ/GLB detects better on photos")
    shape = trimesh.Trimesh(mesh.vertices, mesh.faces)  # vertices merged: an STL's triangles, a texture's seams
    if not shape.is_watertight:
        imported.warnings.append(f"not watertight ({len(open_edges(shape))} open edges): through its holes the "
                                 "renders show its inside (back faces, shaded as seen from behind), a look the real "
                                 "object does not have; the symmetry test and the box are not affected")
    return imported


def open_edges(mesh: trimesh.Trimesh) -> np.ndarray:
    """(E, 2) the edges of one face only."""
    return mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]


def read_coloured_mesh(path: Path) -> tuple[trimesh.Trimesh, str]:
    """The file's meshes (a scene's parts moved into place) as one mesh in file units with vertex colours, and
    what they came from: "vertex colours", "face colours", "texture", "material colour" or "none"."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mesh file not found")
    try:
        scene = trimesh.load(path, force="scene", process=False)
    except Exception as err:  # trimesh raises assorted errors for unknown or broken files
        raise ValueError(f"{path}: not a mesh trimesh can read ({type(err).__name__}: {err}); OBJ, PLY, STL, "
                         "GLB/glTF and OFF are") from err
    parts = [g for g in scene.dump(concatenate=False) if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not parts:
        raise ValueError(f"{path}: holds no triangles (a point cloud or an empty file?)")
    coloured = [vertex_coloured(part) for part in parts]
    sources = {source for _, source in coloured}
    if sources == {"none"}:
        return trimesh.util.concatenate([mesh for mesh, _ in coloured]), "none"
    for mesh, source in coloured:
        if source == "none":
            mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(GREY, (len(mesh.vertices), 1)))
    mesh = trimesh.util.concatenate([mesh for mesh, _ in coloured])
    return mesh, ", ".join(sorted(sources - {"none"}))


def vertex_coloured(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, str]:
    """``mesh`` with its colours on its vertices, and where they came from (``read_coloured_mesh``)."""
    kind = mesh.visual.kind
    if kind == "vertex":
        return mesh, "vertex colours"
    if kind == "face":  # each face its own vertices: averaging over the faces around a vertex would blur them
        face_colours = np.asarray(mesh.visual.face_colors)
        mesh = mesh.copy()
        mesh.unmerge_vertices()
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.repeat(face_colours, 3, axis=0))
        return mesh, "face colours"
    if kind == "texture":
        material, uv = mesh.visual.material, mesh.visual.uv
        if uv is None or getattr(material, "image", None) is None:
            colour = np.asarray(material.main_color, np.uint8)
            return trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=np.tile(colour, (len(mesh.vertices), 1)),
                                   process=False), "material colour"
        mesh = subdivided_for_texture(mesh)
        return trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.visual.to_color().vertex_colors,
                               process=False), "texture"
    return mesh, "none"


def subdivided_for_texture(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A textured mesh split (with its UVs) until its edges are under 1/TEXTURE_SAMPLES_PER_SIDE of its extent
    or it has TEXTURE_MAX_FACES faces: the texture is then sampled densely enough when baked to vertices."""
    vertices, faces, uv = mesh.vertices, mesh.faces, mesh.visual.uv
    longest_edge = mesh.extents.max() / TEXTURE_SAMPLES_PER_SIDE
    while 4 * len(faces) <= TEXTURE_MAX_FACES:
        edges = np.linalg.norm(vertices[faces] - vertices[np.roll(faces, 1, axis=1)], axis=-1)
        if edges.max() <= longest_edge:
            break
        vertices, faces, attributes = trimesh.remesh.subdivide(vertices, faces, vertex_attributes={"uv": uv})
        uv = attributes["uv"]
    visual = trimesh.visual.TextureVisuals(uv=uv, material=mesh.visual.material)
    return trimesh.Trimesh(vertices, faces, visual=visual, process=False)


@dataclass
class AddedObject:
    """What ``add_mesh_files`` made of one file: its model, name, how its units and symmetries were decided."""

    model: ObjectModel
    name: str
    imported: ImportedMesh
    symmetry: str          # the setting that decided them: "auto", "none" or a spec
    symmetries: Symmetries


def object_symmetries(mesh: trimesh.Trimesh, diameter: float, symmetry: str) -> Symmetries:
    """``symmetry``: "auto" (tested, ``detect_symmetries``), "none", or a spec (``symmetries_from_spec``)."""
    if symmetry == "auto":
        return detect_symmetries(mesh, diameter)
    if symmetry == "none":
        return NO_SYMMETRY
    return symmetries_from_spec(symmetry, mesh)


def add_mesh_files(paths: Sequence[str | Path], root: str | Path, units: str | None = None,
                   symmetry: str = "auto") -> list[AddedObject]:
    """Add each mesh file of ``paths`` to the BOP models folder ``root/models`` (made when missing) as the next
    object id (``obj_000001.ply``, ... in millimetres, with ``models_info.json`` and ``names.json``), named by
    its file name. A name already there is a ValueError; nothing is written unless every file is read."""
    root = Path(root)
    info_path = root / "models" / "models_info.json"
    existing = sorted(load_models_info(info_path)) if info_path.is_file() else []
    names = read_object_names(root) if existing else {}
    taken = set(names.values())
    added, next_id = [], max(existing, default=0) + 1
    for path in paths:
        name = Path(path).stem
        if name in taken:
            raise ValueError(f"{path}: an object named {name!r} is in {root / 'models'} already; rename the file")
        imported = import_mesh(path, units)
        model = object_model_from_mesh(next_id, imported.mesh)
        symmetries = object_symmetries(imported.mesh, model.diameter, symmetry)
        model = replace(model, symmetries_discrete=symmetries.discrete, symmetries_continuous=symmetries.continuous)
        added.append(AddedObject(model, name, imported, symmetry, symmetries))
        taken.add(name)
        next_id += 1
    write_models(root, {a.model.obj_id: a.model for a in added}, names={a.model.obj_id: a.name for a in added},
                 append=True)
    return added
