"""``python -m ssd6d.objects add``: your own objects, from mesh files to a BOP models folder to train on.

    python -m ssd6d.objects add mug.ply drill.obj --out my_objects/
    python -m ssd6d.objects add box.stl --out my_objects/ units=cm symmetry=none   # appends object 3
    python -m ssd6d.train +exp=custom objects=my_objects/ camera=camera.json       # then train on them

Writes ``<out>/models/``: each mesh (OBJ, PLY, STL, GLB/glTF, ... through trimesh) as ``obj_%06d.ply`` in
millimetres with vertex colours (a texture baked to them), ``models_info.json`` (diameter, box, symmetries in
BOP's format) and ``names.json`` (the file names, which the checkpoint's objects take). An existing folder
gets the next ids. For each file it prints the units it guessed from the size (``units=m|cm|mm|in`` says
them), the symmetries it found by testing rotations against the mesh (``symmetry=none``, or e.g. ``z:2``,
``z:inf,x:2``, says them) and what a mesh without colours or with holes costs. ``ssd6d.data.mesh_import``
does the work; ``--units``/``--symmetry``/``--out`` are the same settings as ``units=``, ``symmetry=``, ``out=``.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence

from ssd6d.data.mesh_import import UNITS, AddedObject, add_mesh_files
from ssd6d.io import MM_PER_M

SETTINGS = ("out", "units", "symmetry")


def as_flags(argv: Sequence[str]) -> list[str]:
    """``units=mm`` (the key=value form of the other commands) as ``--units=mm``; every other token as it is."""
    pattern = re.compile(rf"^({'|'.join(SETTINGS)})=")
    return [f"--{token}" if pattern.match(token) else token for token in argv]


def report(added: AddedObject) -> str:
    """What was made of one file and how its units and symmetries were decided, for people."""
    imported, model = added.imported, added.model
    size_mm = " x ".join(f"{v * MM_PER_M:.1f}" for v in model.bbox_size)
    units = (f"{imported.extent:.6g} units across: {imported.units} (guessed from the size; units=m|cm|mm|in "
             "if not)" if imported.units_guessed else f"{imported.extent:.6g} {imported.units} across (units=)")
    lines = [f"{imported.path} -> obj_{model.obj_id:06d}.ply ({added.name}, object {model.obj_id})",
             (f"  units: {units}; {size_mm} mm, diameter {model.diameter * MM_PER_M:.1f} mm; "
              f"{len(imported.mesh.faces)} faces, colours: {imported.colours}"),
             f"  symmetry ({added.symmetry}): {added.symmetries.describe()}"]
    if abs(imported.offset).max() * MM_PER_M > 0.01:
        offset = ", ".join(f"{v * MM_PER_M:.1f}" for v in imported.offset)
        lines.append(f"  centred on its box: moved by ({offset}) mm")
    lines += [f"  warning: {warning}" for warning in imported.warnings]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[AddedObject]:
    parser = argparse.ArgumentParser(prog="python -m ssd6d.objects", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    add = commands.add_parser("add", help="add mesh files to a BOP models folder")
    add.add_argument("meshes", nargs="+", help="mesh files: OBJ, PLY, STL, GLB/glTF, OFF, ...")
    add.add_argument("--out", required=True, help="the folder to write (its models/ gets the objects)")
    add.add_argument("--units", choices=sorted(UNITS), default=None,
                     help="the files' units (default: guessed from their size, and printed)")
    add.add_argument("--symmetry", default="auto",
                     help="auto (tested against each mesh), none, or <axis>:<order>,... e.g. z:2, z:inf,x:2")
    args = parser.parse_args(as_flags(sys.argv[1:] if argv is None else argv))
    try:
        added = add_mesh_files(args.meshes, args.out, args.units, args.symmetry)
    except (OSError, ValueError) as err:
        parser.exit(2, f"error: {err}\n")
    for one in added:
        print(report(one))
    print(f"wrote {len(added)} object(s) to {args.out}/models (models_info.json, names.json); train on them with\n"
          f"  python -m ssd6d.train +exp=custom objects={args.out} camera=<camera.json, or a photo with EXIF>")
    return added


if __name__ == "__main__":
    main()
