"""Tests for ssd6d.data.bop: the real LM-O slice, round trips in tmp_path, and bad input."""

import json
import shutil

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from ssd6d.data.bop import (
    BopFormatError,
    GtInstance,
    PoseEstimate,
    SceneWriter,
    load_frames,
    load_models,
    load_models_info,
    load_scene,
    load_targets,
    object_model_from_mesh,
    read_object_names,
    read_results_csv,
    write_models,
    write_results_csv,
    write_scene,
)
from ssd6d.data.synthetic_scenes import _box_of_mask

# ----------------------------------------------------------------------------------------------
# Real data: the LM-O slice


@pytest.fixture(scope="module")
def lmo_models(lmo_dir):
    return load_models(lmo_dir, obj_ids=[1, 10, 11])


def test_models_are_in_metres(lmo_models):
    ape = lmo_models[1]
    assert ape.diameter == pytest.approx(0.102099, abs=1e-9)
    # Independent references: largest vertex distance and trimesh's minimum bounding sphere.
    max_distance = pdist(ape.mesh.convex_hull.vertices).max()
    sphere_diameter = 2 * trimesh.nsphere.minimum_nsphere(ape.mesh.vertices)[1]
    assert ape.diameter == pytest.approx(max_distance, rel=0.01)
    assert max_distance <= sphere_diameter <= 1.05 * ape.diameter
    np.testing.assert_allclose(ape.bbox_min, ape.mesh.bounds[0], atol=1e-4)
    np.testing.assert_allclose(ape.bbox_size, ape.mesh.extents, atol=1e-4)
    # First vertex of obj_000001.ply: "-23.0565 17.4191 -6.756 ... 148 57 57 255" (mm, RGBA).
    np.testing.assert_allclose(ape.mesh.vertices[0], [-0.0230565, 0.0174191, -0.006756], atol=1e-9)
    np.testing.assert_array_equal(ape.mesh.visual.vertex_colors[0], [148, 57, 57, 255])
    assert len(ape.mesh.vertices) == 5841  # process=False keeps every vertex


def test_eggbox_and_glue_symmetries(lmo_models):
    assert not lmo_models[1].is_symmetric
    for obj_id in (10, 11):
        model = lmo_models[obj_id]
        assert model.is_symmetric and model.symmetries_discrete.shape == (1, 4, 4)
        assert model.symmetries_continuous == ()
    T = lmo_models[10].symmetries_discrete[0]
    assert T[0, 3] == pytest.approx(0.232611e-3)  # 0.232611 mm in models_info.json
    # The eggbox symmetry is (about) a half turn around z.
    assert Rotation.from_matrix(T[:3, :3]).magnitude() == pytest.approx(np.pi, abs=0.02)
    # It maps the mesh onto itself, unlike a quarter turn.
    vertices = lmo_models[10].mesh.vertices
    tree = cKDTree(vertices)
    mapped = vertices @ T[:3, :3].T + T[:3, 3]
    quarter = vertices @ Rotation.from_euler("z", 90, degrees=True).as_matrix().T
    assert np.median(tree.query(mapped)[0]) < 0.002
    assert np.median(tree.query(quarter)[0]) > 3 * np.median(tree.query(mapped)[0])


def test_lmo_frames(lmo_dir):
    frames = load_scene(lmo_dir, 2)
    assert len(frames) == 20
    assert sum(len(f.instances) for f in frames) == 158
    assert [f.im_id for f in frames] == sorted(f.im_id for f in frames)
    camera = json.loads((lmo_dir / "camera.json").read_text())
    K = [[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1]]
    for frame in frames:
        np.testing.assert_allclose(frame.K, K)
        assert frame.depth_path is None and frame.read_depth() is None
    first = frames[0].instances[0]  # scene_gt(_info).json, image 3, instance 0
    assert frames[0].im_id == 3 and first.obj_id == 1
    np.testing.assert_allclose(first.t, [0.16168945982, -0.11374032768, 1.11283112737])
    # scene_gt_info.json: bbox_obj [388, 164, 34, 45], bbox_visib [401, 164, 20, 33] (w = last - first column)
    np.testing.assert_allclose(first.bbox_obj, [388, 164, 388 + 34 + 1, 164 + 45 + 1])
    np.testing.assert_allclose(first.bbox_visib, [401, 164, 401 + 20 + 1, 164 + 33 + 1])
    assert first.visib_fract == pytest.approx(0.19964507542147295)
    for inst in (i for f in frames for i in f.instances):
        # LM-O GT rotations are orthonormal only to ~2e-3 (as stored); proper rotations all the same.
        np.testing.assert_allclose(inst.R @ inst.R.T, np.eye(3), atol=3e-3)
        assert np.linalg.det(inst.R) > 0.99
    hidden = next(f for f in frames if f.im_id == 97).instances[5]  # no visible pixel
    np.testing.assert_array_equal(hidden.bbox_visib, [-1, -1, -1, -1])
    assert hidden.visib_fract == 0.0


def test_lmo_rgb_matches_opencv(lmo_dir):
    frame = load_scene(lmo_dir, 2)[0]
    rgb = frame.read_rgb()
    reference = cv2.cvtColor(cv2.imread(str(frame.rgb_path)), cv2.COLOR_BGR2RGB)
    assert rgb.shape == (3, 480, 640) and rgb.dtype.is_floating_point
    np.testing.assert_allclose(rgb.permute(1, 2, 0).numpy() * 255, reference, atol=1e-3)


def test_lmo_pose_projects_onto_box(lmo_dir, lmo_models):
    """Mesh (m) under the GT pose (m) projects onto bbox_obj: the units of both conversions agree."""
    frame = load_scene(lmo_dir, 2)[0]
    inst = frame.instances[0]
    points, _ = cv2.projectPoints(
        lmo_models[inst.obj_id].mesh.vertices, cv2.Rodrigues(inst.R)[0], inst.t, frame.K, None
    )
    points = points.reshape(-1, 2)
    projected = np.concatenate([points.min(0), points.max(0)])
    np.testing.assert_allclose(projected, inst.bbox_obj, atol=2.0)


def test_lmo_targets(lmo_dir):
    targets = load_targets(lmo_dir)
    assert len(targets) == 150
    assert targets[0] == {"scene_id": 2, "im_id": 3, "obj_id": 1, "inst_count": 1}
    frames = load_frames(lmo_dir, "test", targets=targets[:7] + targets[-1:])
    assert [(f.scene_id, f.im_id) for f in frames] == [(2, 3), (2, targets[-1]["im_id"])]
    assert len(load_frames(lmo_dir)) == 20


# ----------------------------------------------------------------------------------------------
# Round trips in tmp_path


def _random_pose(rng):
    return Rotation.random(random_state=rng).as_matrix(), rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 1.5])


def _frames(rng, count=3, size=(24, 32)):
    """(im_id, rgb uint8, depth metres, K, instances) with arbitrary but valid content."""
    frames = []
    for im_id in range(count):
        rgb = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
        depth = rng.uniform(0.3, 2.0, size) * (rng.random(size) > 0.2)  # 0 = no measurement
        K = np.array([[500.0 + im_id, 0, 16.5], [0, 510.0, 12.25], [0, 0, 1]])
        instances = []
        for obj_id in (1, 2, 2)[: im_id + 1]:
            R, t = _random_pose(rng)
            x, y = rng.integers(0, 20, 2)
            instances.append(
                GtInstance(
                    obj_id, R, t, np.array([x, y, x + 7, y + 5.5]), np.array([x, y, x + 3, y + 4]), 0.4
                )
            )
        instances[0] = GtInstance(
            1, *_random_pose(rng), np.array([0, 0, 5, 5]), np.array([-1, -1, -1, -1]), 0.0
        )
        frames.append((im_id * 5, rgb, depth, K, instances))
    return frames


def _assert_same_frame(frame, expected, depth_scale):
    im_id, rgb, depth, K, instances = expected
    assert frame.im_id == im_id
    np.testing.assert_array_equal(frame.K, K)
    np.testing.assert_array_equal((frame.read_rgb().permute(1, 2, 0).numpy() * 255).round(), rgb)
    np.testing.assert_allclose(frame.read_depth().numpy(), depth, atol=depth_scale / 2 * 1e-3 + 1e-7)
    assert len(frame.instances) == len(instances)
    for got, want in zip(frame.instances, instances):
        assert got.obj_id == want.obj_id
        np.testing.assert_array_equal(got.R, want.R)
        np.testing.assert_allclose(got.t, want.t, rtol=1e-14)
        np.testing.assert_array_equal(got.bbox_obj, want.bbox_obj)
        np.testing.assert_array_equal(got.bbox_visib, want.bbox_visib)
        assert got.visib_fract == want.visib_fract


def test_scene_round_trip(tmp_path):
    frames = _frames(np.random.default_rng(0))
    write_scene(tmp_path, 7, frames, split="train", depth_scale=0.1)
    loaded = load_scene(tmp_path, 7, split="train")
    assert [f.scene_id for f in loaded] == [7, 7, 7]
    for frame, expected in zip(loaded, frames):
        assert frame.depth_scale == 0.1
        _assert_same_frame(frame, expected, depth_scale=0.1)
    # On disk it is BOP: xywh boxes (w = x2 - x1 - 1, see test_scene_boxes_are_bop_xywh) and millimetres.
    info = json.loads((tmp_path / "train/000007/scene_gt_info.json").read_text())
    x, y = frames[1][4][1].bbox_obj[:2]
    assert info["5"][1]["bbox_obj"] == [x, y, 6, 4.5]
    gt = json.loads((tmp_path / "train/000007/scene_gt.json").read_text())
    np.testing.assert_allclose(gt["5"][1]["cam_t_m2c"], frames[1][4][1].t * 1000)


def test_scene_boxes_are_bop_xywh(tmp_path):
    """A mask's box as ssd6d.data.synthetic_scenes measures it (pixel edges, x2 = last column + 1) goes to the file as the
    BOP toolkit writes it (calc_2d_bbox: w = last column - first) and comes back identical; so does the
    no-visible-pixel marker."""
    mask = np.zeros((24, 32), bool)
    mask[5:9, 3:11] = True  # rows 5..8, columns 3..10
    mask[12, 7] = True  # one more pixel: rows 5..12
    box = _box_of_mask(mask)
    np.testing.assert_array_equal(box, [3, 5, 11, 13])
    instances = [GtInstance(1, np.eye(3), np.array([0.0, 0.0, 1.0]), box, np.array([-1.0, -1, -1, -1]), 0.0)]
    write_scene(tmp_path, 0, [(0, np.zeros((24, 32, 3), np.uint8), None, np.eye(3), instances)])
    info = json.loads((tmp_path / "train/000000/scene_gt_info.json").read_text())["0"][0]
    assert info["bbox_obj"] == [3, 5, 10 - 3, 12 - 5]  # x, y, last column - first, last row - first
    assert info["bbox_visib"] == [-1, -1, -1, -1]
    (got,) = load_scene(tmp_path, 0, split="train")[0].instances
    np.testing.assert_array_equal(got.bbox_obj, box)
    np.testing.assert_array_equal(got.bbox_visib, [-1, -1, -1, -1])


def test_scene_without_depth_and_jpg(tmp_path):
    frames = [(i, rgb, None, K, inst) for i, rgb, _, K, inst in _frames(np.random.default_rng(1), 2)]
    write_scene(tmp_path, 1, frames, rgb_ext=".jpg")
    loaded = load_scene(tmp_path, 1, split="train")
    assert [f.rgb_path.suffix for f in loaded] == [".jpg", ".jpg"]
    assert loaded[0].depth_path is None
    # JPEG is lossy; a flat image survives it.
    flat = np.full((16, 16, 3), 0.25)
    write_scene(tmp_path, 2, [(0, flat, None, np.eye(3), [])], rgb_ext=".jpg")
    image = load_scene(tmp_path, 2, split="train")[0].read_rgb()
    np.testing.assert_allclose(image.numpy(), 64 / 255, atol=2 / 255)


def test_scene_writer_resumes_without_duplicates(tmp_path):
    frames = _frames(np.random.default_rng(2), 3)
    with SceneWriter(tmp_path, 0) as writer:
        for im_id, rgb, depth, K, inst in frames[:2]:
            writer.add_frame(im_id, rgb, K, inst, depth)
    # A crashed run: frame 2 added but never flushed (no close, flush_every not reached).
    crashed = SceneWriter(tmp_path, 0, flush_every=100)
    im_id, rgb, depth, K, inst = frames[2]
    crashed.add_frame(im_id, rgb, K, inst, depth)
    assert [f.im_id for f in load_scene(tmp_path, 0, "train")] == [0, 5]
    # An interrupted flush: scene_camera.json already lists the frame, scene_gt.json not yet.
    camera_path = tmp_path / "train/000000/scene_camera.json"
    camera = json.loads(camera_path.read_text())
    camera["10"] = camera["5"]
    camera_path.write_text(json.dumps(camera))

    with SceneWriter(tmp_path, 0) as resumed:
        assert resumed.im_ids == [0, 5] and 5 in resumed and 10 not in resumed
        with pytest.raises(ValueError, match="image 5 is already written"):
            resumed.add_frame(5, rgb, K, inst, depth)
        resumed.add_frame(im_id, rgb, K, inst, depth)
    loaded = load_scene(tmp_path, 0, "train")
    assert [f.im_id for f in loaded] == [0, 5, 10]
    for frame, expected in zip(loaded, frames):
        _assert_same_frame(frame, expected, depth_scale=0.1)
    assert not list((tmp_path / "train/000000").rglob(".*tmp*"))  # no temporary file left behind


def test_scene_writer_rejects_bad_frames(tmp_path):
    writer = SceneWriter(tmp_path, 0)
    K, rgb = np.eye(3), np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="exceeds the 16-bit range"):
        writer.add_frame(0, rgb, K, [], depth=np.full((4, 4), 7.0))
    with pytest.raises(ValueError, match="bbox_obj, bbox_visib and visib_fract are required"):
        writer.add_frame(1, rgb, K, [GtInstance(1, np.eye(3), np.ones(3))])
    with pytest.raises(ValueError, match=r"rgb must be uint8 or float in \[0, 1\]"):
        writer.add_frame(2, np.full((4, 4, 3), 2.0), K, [])


def test_models_round_trip(tmp_path):
    box = trimesh.creation.box(extents=(0.05, 0.08, 0.12))
    box.visual.vertex_colors = np.random.default_rng(3).integers(
        0, 256, (len(box.vertices), 4), dtype=np.uint8
    )
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    flip[:3, 3] = [0.001, 0.002, 0.0]
    models = {
        3: object_model_from_mesh(3, box, symmetries_discrete=flip[None]),
        4: object_model_from_mesh(
            4,
            trimesh.creation.cylinder(0.03, 0.1),
            symmetries_continuous=({"axis": np.array([0.0, 0, 1]), "offset": np.array([0, 0, 0.01])},),
        ),
    }
    assert models[3].diameter == pytest.approx(np.linalg.norm([0.05, 0.08, 0.12]))
    write_models(tmp_path, models)
    loaded = load_models(tmp_path)
    assert sorted(loaded) == [3, 4]
    for obj_id, model in models.items():
        got = loaded[obj_id]
        np.testing.assert_allclose(got.mesh.vertices, model.mesh.vertices, atol=1e-7)
        np.testing.assert_array_equal(got.mesh.faces, model.mesh.faces)
        assert got.diameter == pytest.approx(model.diameter, rel=1e-12)
        np.testing.assert_allclose(got.bbox_size, model.bbox_size, rtol=1e-12)
        np.testing.assert_allclose(got.symmetries_discrete, model.symmetries_discrete, atol=1e-15)
    np.testing.assert_array_equal(loaded[3].mesh.visual.vertex_colors, box.visual.vertex_colors)
    (sym,) = loaded[4].symmetries_continuous
    np.testing.assert_allclose(sym["offset"], [0, 0, 0.01])
    assert loaded[4].is_symmetric and loaded[3].is_symmetric


def test_results_csv_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    estimates = [
        PoseEstimate(2, 3 + i, 1 + i, float(rng.random()), *_random_pose(rng), time=0.125) for i in range(4)
    ]
    estimates.append(PoseEstimate(2, 9, 5, 0.5, np.eye(3), np.array([0.0, 0.0, 1.0])))
    path = tmp_path / "ssd6d_lmo-test.csv"
    write_results_csv(path, estimates)
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    assert lines[-1] == "2,9,5,0.5,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,0.0 0.0 1000.0,-1.0"
    read = read_results_csv(path)
    assert len(read) == len(estimates)
    for got, want in zip(read, estimates):
        assert (got.scene_id, got.im_id, got.obj_id, got.score, got.time) == (
            want.scene_id,
            want.im_id,
            want.obj_id,
            want.score,
            want.time,
        )
        np.testing.assert_array_equal(got.R, want.R)
        np.testing.assert_allclose(got.t, want.t, rtol=1e-15)


# ----------------------------------------------------------------------------------------------
# Bad input


@pytest.fixture
def small_scene(tmp_path):
    write_scene(tmp_path, 3, _frames(np.random.default_rng(5), 2), split="test")
    return tmp_path, tmp_path / "test/000003/scene_gt.json"


def _edit_json(path, edit):
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_scene_gt_wrong_length(small_scene):
    root, gt_path = small_scene
    _edit_json(gt_path, lambda gt: gt["5"][1]["cam_R_m2c"].pop())
    with pytest.raises(
        BopFormatError, match=r"scene_gt\.json: image 5 instance 1: 'cam_R_m2c' has 8 values, expected 9"
    ):
        load_scene(root, 3)


def test_scene_gt_missing_key(small_scene):
    root, gt_path = small_scene
    _edit_json(gt_path, lambda gt: gt["0"][0].pop("obj_id"))
    with pytest.raises(BopFormatError, match=r"scene_gt\.json: image 0 instance 0: missing key 'obj_id'"):
        load_scene(root, 3)


def test_scene_gt_not_json(small_scene):
    root, gt_path = small_scene
    gt_path.write_text('{"0": [')
    with pytest.raises(BopFormatError, match=r"scene_gt\.json: not valid JSON"):
        load_scene(root, 3)


def test_scene_gt_info_disagrees_with_scene_gt(small_scene):
    root, gt_path = small_scene
    _edit_json(gt_path.with_name("scene_gt_info.json"), lambda info: info["5"].pop())
    with pytest.raises(BopFormatError, match=r"scene_gt_info\.json: image 5: 1 instances, expected 2"):
        load_scene(root, 3)


def test_missing_files_and_folders(small_scene):
    root, gt_path = small_scene
    with pytest.raises(BopFormatError, match=r"test/000004: scene folder not found"):
        load_scene(root, 4)
    with pytest.raises(BopFormatError, match=r"val: split folder not found"):
        load_frames(root, "val")
    (gt_path.parent / "rgb/000005.png").unlink()
    with pytest.raises(BopFormatError, match=r"rgb: no image 000005\.png or \.jpg"):
        load_scene(root, 3)
    gt_path.with_name("scene_camera.json").unlink()
    with pytest.raises(BopFormatError, match=r"scene_camera\.json: file not found"):
        load_scene(root, 3)


@pytest.fixture
def small_models(tmp_path):
    write_models(tmp_path, {7: object_model_from_mesh(7, trimesh.creation.box(extents=(0.1, 0.1, 0.1)))})
    return tmp_path / "models"


def test_missing_ply(small_models):
    (small_models / "obj_000007.ply").unlink()
    with pytest.raises(BopFormatError, match=r"models/obj_000007\.ply: model file not found"):
        load_models(small_models.parent)


def test_mesh_in_metres_is_rejected(small_models):
    shutil.copy(small_models / "obj_000007.ply", small_models / "mm.ply")
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(small_models / "obj_000007.ply")  # metres
    with pytest.raises(
        BopFormatError, match=r"obj_000007\.ply: mesh extent 0\.1 .*\(ratio 0\.001\).* means metres"
    ):
        load_models(small_models.parent)


def test_models_info_in_metres_is_rejected(lmo_dir, tmp_path):
    info = json.loads((lmo_dir / "models/models_info.json").read_text())
    metres = {
        k: {key: v / 1000 if key != "symmetries_discrete" else v for key, v in d.items()}
        for k, d in info.items()
    }
    (tmp_path / "models_info.json").write_text(json.dumps(metres))
    with pytest.raises(BopFormatError, match=r"object 1: 'diameter' 0\.102099 is implausible in millimetres"):
        load_models_info(tmp_path / "models_info.json")
    bad = {"1": {**info["1"], "diameter": 500.0}}
    (tmp_path / "models_info.json").write_text(json.dumps(bad))
    with pytest.raises(BopFormatError, match=r"'diameter' 500 mm is inconsistent with box size"):
        load_models_info(tmp_path / "models_info.json")


def test_results_csv_bad_row(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.5,1 0 0 0 1 0 0 0,0 0 1000,-1\n")
    with pytest.raises(BopFormatError, match=r"bad\.csv: line 2: 'R' has 8 values"):
        read_results_csv(path)
    path.write_text("scene,im\n")
    with pytest.raises(BopFormatError, match=r"bad\.csv: header must be"):
        read_results_csv(path)


def test_appending_models_keeps_the_objects_there_and_their_names(small_models):
    root = small_models.parent
    write_models(root, {8: object_model_from_mesh(8, trimesh.creation.icosphere(radius=0.02))}, names={8: "ball"},
                 append=True)
    assert sorted(load_models(root)) == [7, 8] and read_object_names(root) == {8: "ball"}
    with pytest.raises(BopFormatError, match=r"models_info\.json: objects \[8\] are there already"):
        write_models(root, {8: object_model_from_mesh(8, trimesh.creation.icosphere(radius=0.02))}, append=True)
    write_models(root, {7: object_model_from_mesh(7, trimesh.creation.box(extents=(0.1, 0.1, 0.1)))})
    assert sorted(load_models_info(small_models / "models_info.json")) == [7]  # without append: the folder anew
    assert read_object_names(root) == {}
    (small_models / "names.json").write_text('{"7": ""}')
    with pytest.raises(BopFormatError, match=r"names\.json: names must be non-empty strings, got \{7: ''\}"):
        read_object_names(root)
