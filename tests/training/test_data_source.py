"""ssd6d.training.data_source: early checks of the root and ids, labels config, online vs pre-generated."""

import shutil

import cv2
import numpy as np
import pytest
import torch
import trimesh

from ssd6d.data.synthetic_scenes import scaled_kinect_K
from ssd6d.io import write_camera_json
from ssd6d.training.batches import CollateWithTargets, ComposedBatches, LoaderBatches
from ssd6d.training.data_source import SyntheticTrainingData, check_dataset_objects

TINY = {"image_size": 48, "num_images": 2, "val_images": 1, "width": 64, "height": 48,
        "views": {"level": 1, "inplane_min_deg": -30.0, "inplane_max_deg": 30.0, "inplane_step_deg": 15.0},
        "scene": {"max_objects": 2, "distance_range": [0.3, 0.5], "min_visib_pixels": 10}}


def test_missing_root_and_unknown_ids_are_named(tmp_path, toy_root):
    with pytest.raises(FileNotFoundError, match=f"dataset root {tmp_path / 'nowhere'} does not exist"):
        check_dataset_objects(tmp_path / "nowhere", None)
    with pytest.raises(FileNotFoundError, match="models_info.json not found"):
        check_dataset_objects(tmp_path, None)
    with pytest.raises(ValueError, match=r"object ids \[4\] are not models of .* \(it has \[3, 7\]\)"):
        check_dataset_objects(toy_root, [3, 4])
    with pytest.raises(ValueError, match="object ids"):
        SyntheticTrainingData(toy_root, obj_ids=[99], **TINY)
    assert check_dataset_objects(toy_root, None) == [3, 7]
    assert check_dataset_objects(toy_root, [7]) == [7]


def test_labels_and_meta_follow_the_configuration(toy_root):
    data = SyntheticTrainingData(toy_root, obj_ids=[7], **TINY)
    icosphere = trimesh.creation.icosphere(subdivisions=1).vertices
    assert data.labeler.num_views == int((icosphere[:, 2] >= -1e-6).sum())  # the upper hemisphere, equator in
    assert data.labeler.num_inplanes == 5  # -30, -15, 0, 15, 30
    assert data.labeler.num_classes == 1
    assert data.meta["obj_ids"] == [7] and data.meta["image_size"] == 48
    np.testing.assert_allclose(data.meta["K"], scaled_kinect_K(64, 48))
    assert data.meta["dataset_root"] == str(toy_root.resolve())


def test_pregenerated_folder_holds_the_online_scenes_and_validation_is_held_out(toy_root, tmp_path):
    online = SyntheticTrainingData(toy_root, **TINY)
    folder = SyntheticTrainingData(toy_root, folder=tmp_path / "synth", **TINY)
    folder.prepare()
    written, rendered = folder.train_dataset(), online.train_dataset()
    assert len(written) == len(rendered) == 2
    for i in range(2):
        a, b = written[i], rendered[i]
        torch.testing.assert_close(a["image"], b["image"], atol=1 / 255, rtol=0)  # PNG keeps uint8 exactly
        torch.testing.assert_close(a["boxes"], b["boxes"])
        assert torch.equal(a["labels"], b["labels"]) and torch.equal(a["views"], b["views"])
    val = online.val_dataset()
    assert len(val) == 1
    assert not torch.equal(val[0]["image"], rendered[0]["image"])


def test_composed_batches_by_default_config_and_loader_batches_otherwise(toy_root):
    compose = {"bank_view_level": 0, "crop_size": 32, "num_lights": 1, "cache_dir": None, "prefetch": False}
    composed = SyntheticTrainingData(toy_root, **TINY, compose=compose)
    composed.prepare()
    priors = torch.tensor([[0.0, 0.0, 24.0, 24.0], [12.0, 12.0, 48.0, 48.0]])
    batches = composed.train_batches(CollateWithTargets(priors), batch_size=3)
    assert isinstance(batches, ComposedBatches)
    batch = next(batches(first_step=0))
    assert batch.images.shape == (3, 3, 48, 48) and batch.targets.labels.shape == (3, 2)
    assert composed.view_bank().obj_ids == tuple(composed.obj_ids)
    # the composer's K is the training K scaled to the network input, as the validation renders are
    expected = np.diag([48 / 64, 48 / 48, 1.0]) @ scaled_kinect_K(64, 48)
    np.testing.assert_allclose(composed.composer().K.numpy(), expected)
    online = SyntheticTrainingData(toy_root, **TINY)
    assert isinstance(online.train_batches(CollateWithTargets(priors), batch_size=2), LoaderBatches)


def test_tiles_render_the_centre_tile_of_the_camera_and_meta_keeps_the_camera(toy_root):
    data = SyntheticTrainingData(toy_root, obj_ids=[7], **dict(TINY, width=128, height=96), tiles=3)
    assert (data.meta["width"], data.meta["height"], data.meta["tiles"]) == (128, 96, 3)
    np.testing.assert_allclose(data.meta["K"], scaled_kinect_K(128, 96))  # what detection scales and tiles
    # the centre tile of the 3 x 3 grid, (32, 24)-(96, 72): the camera's focal lengths, its principal point moved
    expected = scaled_kinect_K(128, 96) - np.array([[0, 0, 32], [0, 0, 24], [0, 0, 0]])
    np.testing.assert_allclose(data.generator.K, expected)
    scene = data.generator.generate(0, 0)
    assert scene.rgb.shape == (48, 64, 3)
    assert SyntheticTrainingData(toy_root, obj_ids=[7], **TINY).meta["tiles"] == 1


# a camera that is not the Kinect: fx = fy = 400 at 320 x 240 (the Kinect's fx is 572 at 640 x 480)
FX400_K = np.array([[400.0, 0.0, 150.0], [0.0, 400.0, 110.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def fx400_root(toy_root, tmp_path_factory):
    """The toy root with another camera.json: FX400_K for 320 x 240 images."""
    root = shutil.copytree(toy_root, tmp_path_factory.mktemp("fx400") / "bop")
    write_camera_json(root / "camera.json", FX400_K, 320, 240)
    return root


def test_training_renders_with_the_datasets_camera_scaled_to_the_render_size(fx400_root):
    data = SyntheticTrainingData(fx400_root, **dict(TINY, width=128, height=96, image_size=64))
    # 320 x 240 -> 128 x 96: every entry times 0.4, by hand
    expected = np.array([[160.0, 0.0, 60.0], [0.0, 160.0, 44.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(data.meta["K"], expected, rtol=1e-12)  # what the checkpoint stores
    np.testing.assert_allclose(data.generator.K, expected, rtol=1e-12)
    sample = data.val_dataset()[0]
    np.testing.assert_allclose(sample["K"].numpy(), np.diag([64 / 128, 64 / 96, 1.0]) @ expected, rtol=1e-6)
    # the rendered boxes are those of the meshes projected with this camera (cv2), not with the Kinect's
    checked = 0
    for seed in range(6):
        for inst in data.generator.generate(seed, 0).instances:
            vertices = np.asarray(data.models[inst.obj_id].mesh.vertices)
            uv = cv2.projectPoints(vertices, cv2.Rodrigues(inst.R)[0], inst.t, expected, None)[0].reshape(-1, 2)
            box = np.concatenate([uv.min(0), uv.max(0)])
            if (box[:2] > 0).all() and (box[2:] < [128, 96]).all():  # wholly in the image: not clipped
                # within the pixel grid's rounding and a cone's thin tip; the Kinect's camera: boxes 1.43 x as large
                np.testing.assert_allclose(inst.bbox_obj, box, atol=2.5)
                checked += 1
    assert checked >= 3


def test_the_camera_setting_gives_the_camera_and_a_missing_camera_json_is_named(fx400_root, toy_root, tmp_path):
    fields = {"fx": 400.0, "fy": 400.0, "cx": 150.0, "cy": 110.0, "width": 320, "height": 240}
    given = SyntheticTrainingData(toy_root, **TINY, camera=fields)  # toy_root's own camera.json is the Kinect's
    np.testing.assert_allclose(given.meta["K"], SyntheticTrainingData(fx400_root, **TINY).meta["K"], rtol=1e-12)
    named = SyntheticTrainingData(toy_root, **TINY, camera=fx400_root / "camera.json")
    np.testing.assert_allclose(named.meta["K"], given.meta["K"], rtol=1e-12)
    bare = shutil.copytree(toy_root, tmp_path / "bare")
    (bare / "camera.json").unlink()
    with pytest.raises(FileNotFoundError, match=rf"{bare / 'camera.json'} not found: training renders with the "
                                                r"dataset's camera; give data.camera="):
        SyntheticTrainingData(bare, **TINY)
