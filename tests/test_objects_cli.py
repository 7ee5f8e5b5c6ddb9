"""``python -m ssd6d.objects add``: mesh files the tests make (a textured box, coloured primitives with known
symmetries, one mesh in metres and in millimetres) become a BOP models folder whose units, colours, boxes and
symmetries are checked against trimesh, scipy and hand-computed values."""

import json

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from ssd6d.data.bop import load_models, read_object_names
from ssd6d.geometry.symmetry import symmetry_rotations
from ssd6d.objects import main

SIDE_COLOURS = np.array([[220, 30, 30], [30, 200, 30], [30, 30, 220], [230, 200, 20], [200, 30, 200], [20, 200, 200]])


def coloured(mesh: trimesh.Trimesh, rgb) -> trimesh.Trimesh:
    mesh.visual.vertex_colors = np.tile([*rgb, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    return mesh


def box_sides(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F,) the side 0..5 of each face of a box: 2 * axis + (normal negative)."""
    normals = mesh.face_normals
    return np.argmax(np.abs(normals), axis=1) * 2 + (normals.max(axis=1) < 0.5)


def textured_box(path, extents=(0.08, 0.05, 0.03)):
    """An OBJ (+ MTL + PNG) box whose six sides show six colours of a 3 x 2 texture: one colour per side."""
    box = trimesh.creation.box(extents=extents)
    box.unmerge_vertices()
    image = np.zeros((64, 96, 3), np.uint8)
    for side, colour in enumerate(SIDE_COLOURS):
        row, col = divmod(side, 3)
        image[row * 32:(row + 1) * 32, col * 32:(col + 1) * 32] = colour
    side_of_vertex = np.repeat(box_sides(box), 3)
    row, col = np.divmod(side_of_vertex, 3)
    spread = np.tile([[-0.3, -0.3], [0.3, -0.3], [0.0, 0.3]], (len(box.faces), 1))  # inside each cell
    u = (col + 0.5 + spread[:, 0]) / 3
    v = 1 - (row + 0.5 + spread[:, 1]) / 2  # OBJ's v goes up the image
    box.visual = trimesh.visual.TextureVisuals(uv=np.stack([u, v], 1), image=Image.fromarray(image))
    box.export(path)
    return path


def box_with_knob():
    """180 deg about z and nothing else: a box with a cube on the middle of its top."""
    knob = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    knob.apply_translation((0, 0, 0.03))
    return trimesh.util.concatenate([trimesh.creation.box(extents=(0.1, 0.06, 0.04)), knob])


def add(capsys, *args):
    added = main(["add", *map(str, args)])
    return added, capsys.readouterr().out


def models_info(folder):
    return json.loads((folder / "models" / "models_info.json").read_text())


def test_the_same_mesh_in_metres_and_in_millimetres_becomes_the_same_object(tmp_path, capsys):
    coloured(trimesh.creation.box(extents=(0.2, 0.1, 0.05)), (200, 40, 40)).export(tmp_path / "box_m.ply")
    coloured(trimesh.creation.box(extents=(200, 100, 50)), (200, 40, 40)).export(tmp_path / "box_mm.ply")
    _, out = add(capsys, tmp_path / "box_m.ply", tmp_path / "box_mm.ply", "--out", tmp_path / "objects")
    assert "0.2 units across: m (guessed" in out and "200 units across: mm (guessed" in out
    info = models_info(tmp_path / "objects")
    for entry in info.values():  # models_info in millimetres, the diameter the box's diagonal
        assert [entry[f"size_{a}"] for a in "xyz"] == pytest.approx([200, 100, 50])
        assert [entry[f"min_{a}"] for a in "xyz"] == pytest.approx([-100, -50, -25])
        assert entry["diameter"] == pytest.approx(np.linalg.norm([200, 100, 50]))
    models = load_models(tmp_path / "objects")  # BOP's reader: extents match models_info, metres again
    np.testing.assert_allclose(models[1].mesh.vertices, models[2].mesh.vertices, atol=1e-9)
    assert np.array_equal(models[1].mesh.visual.vertex_colors[:, :3], np.tile([200, 40, 40], (8, 1)))
    assert read_object_names(tmp_path / "objects") == {1: "box_m", 2: "box_mm"}


def test_units_beyond_two_metres_in_millimetres_must_be_given(tmp_path, capsys):
    trimesh.creation.box(extents=(20000, 10000, 5000)).export(tmp_path / "hall.stl")
    with pytest.raises(SystemExit):
        add(capsys, tmp_path / "hall.stl", "--out", tmp_path / "objects")
    assert not (tmp_path / "objects").exists()  # nothing written
    assert "its largest side is 20000 units, 20 m even in millimetres" in capsys.readouterr().err
    _, out = add(capsys, tmp_path / "hall.stl", "--out", tmp_path / "objects", "units=mm")
    assert "20000 mm across (units=)" in out
    assert models_info(tmp_path / "objects")["1"]["size_x"] == pytest.approx(20_000)
    with pytest.raises(SystemExit):  # 200 m: no object
        add(capsys, tmp_path / "hall.stl", "--out", tmp_path / "other", "units=cm")
    assert "20000 cm across is not an object's size" in capsys.readouterr().err


def test_a_texture_is_baked_to_vertex_colours_and_breaks_the_boxs_symmetry(tmp_path, capsys):
    _, out = add(capsys, textured_box(tmp_path / "crate.obj"), "--out", tmp_path / "objects")
    assert "colours: texture" in out and "symmetry (auto): none" in out
    mesh = load_models(tmp_path / "objects")[1].mesh
    assert len(mesh.faces) > 1000  # subdivided, so that the texture is sampled densely
    colours = mesh.visual.vertex_colors[:, :3].astype(int)
    for side, colour in enumerate(SIDE_COLOURS):  # each side shows its texture cell's colour
        on_side = np.unique(mesh.faces[box_sides(mesh) == side])
        np.testing.assert_allclose(colours[on_side].mean(axis=0), colour, atol=3)
    # the plain box (no colours) has a box's three 180 deg turns
    trimesh.creation.box(extents=(0.08, 0.05, 0.03)).export(tmp_path / "plain.stl")
    _, out = add(capsys, tmp_path / "plain.stl", "--out", tmp_path / "objects")
    assert "2-fold about x" in out and "2-fold about y" in out and "2-fold about z" in out
    assert "warning: no colours: it renders a uniform grey" in out


def test_a_cylinder_is_continuous_about_its_axis_and_turns_over(tmp_path, capsys):
    cylinder = coloured(trimesh.creation.cylinder(radius=0.03, height=0.1), (40, 40, 200))
    cylinder.apply_translation((0.01, 0.02, 0.05))  # off the origin: centred on its box when added
    cylinder.export(tmp_path / "can.ply")
    _, out = add(capsys, tmp_path / "can.ply", "--out", tmp_path / "objects")
    assert "continuous about z; 2-fold about x" in out and "moved by (-10.0, -20.0, -50.0) mm" in out
    (entry,) = models_info(tmp_path / "objects").values()
    (continuous,) = entry["symmetries_continuous"]
    assert abs(np.dot(continuous["axis"], [0, 0, 1])) == pytest.approx(1.0)
    np.testing.assert_allclose(continuous["offset"], 0.0, atol=0.2)  # mm: through the centre
    (flip,) = entry["symmetries_discrete"]
    rotvec = Rotation.from_matrix(np.reshape(flip, (4, 4))[:3, :3]).as_rotvec()
    assert np.linalg.norm(rotvec) == pytest.approx(np.pi) and abs(rotvec[2]) < 1e-6  # 180 deg about an axis in xy
    model = load_models(tmp_path / "objects")[1]
    assert len(symmetry_rotations(model.symmetries_discrete, model.symmetries_continuous)) == 36 * 2


def test_discrete_symmetries_are_found_and_listed_as_their_whole_group(tmp_path, capsys):
    coloured(box_with_knob(), (200, 200, 40)).export(tmp_path / "knob.ply")
    coloured(trimesh.creation.cylinder(radius=0.04, height=0.02, sections=3), (40, 200, 40)).export(tmp_path / "tri.ply")
    _, out = add(capsys, tmp_path / "knob.ply", tmp_path / "tri.ply", "--out", tmp_path / "objects")
    info = models_info(tmp_path / "objects")
    (turn,) = info["1"]["symmetries_discrete"]  # the knob: 180 deg about z alone
    assert Rotation.from_matrix(np.reshape(turn, (4, 4))[:3, :3]).as_rotvec() == pytest.approx([0, 0, np.pi])
    assert "symmetries_continuous" not in info["1"]
    # the triangular prism: D3, its 5 non-identity rotations, 120 and 240 deg about z among them
    rotations = Rotation.from_matrix([np.reshape(T, (4, 4))[:3, :3] for T in info["2"]["symmetries_discrete"]])
    assert len(rotations) == 5
    turns_about_z = sorted(np.degrees(np.abs(r[2])) for r in rotations.as_rotvec() if abs(r[2]) > 1e-3)
    assert turns_about_z == pytest.approx([120, 120])  # +120 and -120
    assert "3-fold about z" in out


def test_settings_decide_units_and_symmetry_and_a_folder_grows(tmp_path, capsys):
    coloured(box_with_knob(), (200, 200, 40)).export(tmp_path / "knob.ply")
    add(capsys, tmp_path / "knob.ply", "--out", tmp_path / "objects", "symmetry=none")
    assert "symmetries_discrete" not in models_info(tmp_path / "objects")["1"]
    coloured(trimesh.creation.box(extents=(4, 2, 1)), (90, 90, 90)).export(tmp_path / "slab.ply")
    _, out = add(capsys, tmp_path / "slab.ply", "--out", tmp_path / "objects", "--units", "cm", "--symmetry", "z:inf")
    assert "slab.ply -> obj_000002.ply (slab, object 2)" in out and "continuous about z" in out
    info = models_info(tmp_path / "objects")
    assert sorted(info) == ["1", "2"] and info["2"]["size_x"] == pytest.approx(40.0)  # 4 cm
    assert read_object_names(tmp_path / "objects") == {1: "knob", 2: "slab"}
    with pytest.raises(SystemExit):  # a name already there
        add(capsys, tmp_path / "slab.ply", "--out", tmp_path / "objects")
    assert "an object named 'slab' is in" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        add(capsys, tmp_path / "knob.ply", "--out", tmp_path / "other", "symmetry=q:2")
    assert "'q:2' is not <axis>:<order>" in capsys.readouterr().err


def test_a_glb_scene_and_an_open_mesh(tmp_path, capsys):
    left = coloured(trimesh.creation.box(extents=(0.05, 0.05, 0.05)), (250, 0, 0))
    right = coloured(trimesh.creation.box(extents=(0.05, 0.05, 0.05)), (0, 0, 250))
    scene = trimesh.Scene()
    scene.add_geometry(left, transform=trimesh.transformations.translation_matrix((-0.05, 0, 0)))
    scene.add_geometry(right, transform=trimesh.transformations.translation_matrix((0.05, 0, 0)))
    scene.export(tmp_path / "pair.glb")
    open_box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    open_box.update_faces(np.arange(len(open_box.faces)) >= 2)  # one side missing
    open_box.export(tmp_path / "tray.ply")
    _, out = add(capsys, tmp_path / "pair.glb", tmp_path / "tray.ply", "--out", tmp_path / "objects")
    info = models_info(tmp_path / "objects")
    assert info["1"]["size_x"] == pytest.approx(150) and info["1"]["size_y"] == pytest.approx(50)  # parts in place
    mesh = load_models(tmp_path / "objects")[1].mesh
    red = mesh.visual.vertex_colors[:, 0] > 200
    assert red.any() and (mesh.vertices[red, 0] < 0).all()  # each part keeps its colour
    assert "warning: not watertight (4 open edges)" in out
