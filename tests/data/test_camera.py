"""The training camera (``ssd6d.data.camera``): a dataset's camera.json or fields, scaled to the render size."""

import os
from pathlib import Path

import numpy as np
import pytest

from ssd6d.assets import LMO_DEMO_ROOT, LMO_FRAMES_ROOT
from ssd6d.data.camera import dataset_camera, scale_intrinsics, training_intrinsics
from ssd6d.data.synthetic_scenes import KINECT_K, scaled_kinect_K
from ssd6d.io import read_camera_json, write_camera_json


def test_scaling_moves_the_principal_point_with_the_image():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 490.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(scale_intrinsics(K, 0.25, 0.5), [[125, 0, 80], [0, 245, 120], [0, 0, 1]])
    # the same as resizing the image: a pixel at (u, v) lands at (u sx, v sy)
    point = np.array([0.1, -0.05, 0.8])
    uv = (K @ point)[:2] / point[2]
    uv_scaled = (scale_intrinsics(K, 0.25, 0.5) @ point)[:2] / point[2]
    np.testing.assert_allclose(uv_scaled, uv * [0.25, 0.5])


@pytest.mark.parametrize("root", [LMO_DEMO_ROOT, LMO_FRAMES_ROOT, os.environ.get("SSD6D_LMO_DIR")])
def test_lmo_camera_json_is_the_kinect_the_shipped_checkpoint_trained_with(root):
    """LM-O's camera.json gives exactly the K training used before it was read (KINECT_K), at every size, so
    the shipped recipe renders the same scenes."""
    if root is None:
        pytest.skip("SSD6D_LMO_DIR is not set (point it at ../shared/data/lmo)")
    K, width, height = dataset_camera(Path(root))
    assert (width, height) == (640, 480) and np.array_equal(K, KINECT_K)
    for size in [(640, 480), (160, 120), (64, 48), (128, 96)]:
        assert np.array_equal(training_intrinsics(Path(root), None, *size), scaled_kinect_K(*size))


def test_a_camera_is_a_file_relative_to_the_root_an_absolute_one_or_its_fields(tmp_path):
    K = np.array([[400.0, 0.0, 150.0], [0.0, 410.0, 110.0], [0.0, 0.0, 1.0]])
    write_camera_json(tmp_path / "camera_primesense.json", K, 320, 240)
    assert read_camera_json(tmp_path / "camera_primesense.json")[1:] == (320, 240)
    relative = dataset_camera(tmp_path, "camera_primesense.json")
    absolute = dataset_camera(tmp_path / "elsewhere", tmp_path / "camera_primesense.json")
    fields = dataset_camera(tmp_path, {"fx": 400, "fy": 410, "cx": 150, "cy": 110, "width": 320, "height": 240})
    for K_got, width, height in (relative, absolute, fields):
        assert np.array_equal(K_got, K) and (width, height) == (320, 240)
    np.testing.assert_allclose(training_intrinsics(tmp_path, "camera_primesense.json", 640, 480),
                               [[800, 0, 300], [0, 820, 220], [0, 0, 1]])


def test_a_missing_or_malformed_camera_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=rf"{tmp_path / 'camera.json'} not found: .*data\.camera="):
        dataset_camera(tmp_path)
    with pytest.raises(ValueError, match=r"data\.camera=\{'fx': 400, 'fy': 400\}: the key 'cx' is missing"):
        dataset_camera(tmp_path, {"fx": 400, "fy": 400})
    with pytest.raises(ValueError, match="fx, fy must be positive"):
        dataset_camera(tmp_path, {"fx": -1, "fy": 400, "cx": 1, "cy": 1, "width": 2, "height": 2})


def photo_with_exif(path, size=(4000, 3000), **tags):
    """A JPEG of ``size`` whose Exif holds ``tags`` (Pillow's ExifTags.Base names); Orientation in IFD0, the
    rest in the Exif IFD, where cameras write them."""
    from PIL import ExifTags, Image

    exif = Image.Exif()
    for name, value in tags.items():
        tag = ExifTags.Base[name]
        (exif if name == "Orientation" else exif.get_ifd(ExifTags.IFD.Exif))[tag] = value
    Image.new("RGB", size).save(path, exif=exif)
    return path


def test_a_photo_gives_its_camera_from_the_35mm_equivalent_focal_length(tmp_path):
    from ssd6d.data.camera import camera_from_photo

    photo = photo_with_exif(tmp_path / "IMG_0001.jpg", FocalLengthIn35mmFilm=26)
    K, width, height = camera_from_photo(photo)
    focal = 26 * 5000 / 43.266615  # 26 mm of the 35 mm frame's 43.27 mm diagonal: the image's 5000 px diagonal
    np.testing.assert_allclose(K, [[focal, 0, 1999.5], [0, focal, 1499.5], [0, 0, 1]], rtol=1e-6)
    assert (width, height) == (4000, 3000)
    # as data.camera: a path that is not a .json is a photo; scaled to the render size like a camera.json
    np.testing.assert_allclose(training_intrinsics(tmp_path, "IMG_0001.jpg", 640, 480), scale_intrinsics(K, 0.16, 0.16))
    turned = photo_with_exif(tmp_path / "portrait.jpg", FocalLengthIn35mmFilm=26, Orientation=6)
    assert camera_from_photo(turned)[1:] == (3000, 4000)  # shown turned, as OpenCV reads it


def test_a_photo_gives_its_camera_from_the_focal_length_and_the_sensor_resolution(tmp_path):
    from ssd6d.data.camera import camera_from_photo

    # 4.25 mm lens, 1000 sensor pixels per mm (unit 4): 4250 px; a 35 mm equivalent would win over it
    photo = photo_with_exif(tmp_path / "a.jpg", FocalLength=4.25, FocalPlaneXResolution=1000.0, FocalPlaneResolutionUnit=4)
    assert camera_from_photo(photo)[0][0, 0] == pytest.approx(4250.0)
    inches = photo_with_exif(tmp_path / "b.jpg", FocalLength=4.25, FocalPlaneXResolution=25400.0)  # unit: inch
    assert camera_from_photo(inches)[0][1, 1] == pytest.approx(4250.0)


def test_a_photo_without_a_usable_focal_length_says_what_its_exif_lacks(tmp_path):
    from ssd6d.data.camera import camera_from_photo

    with pytest.raises(ValueError, match=r"no_exif\.jpg: its Exif has no focal length: .* camera\.json"):
        camera_from_photo(photo_with_exif(tmp_path / "no_exif.jpg"))
    with pytest.raises(ValueError, match=r"FocalLength 4\.25 mm but no sensor size \(FocalPlaneXResolution\)"):
        camera_from_photo(photo_with_exif(tmp_path / "lens_only.jpg", FocalLength=4.25))
    (tmp_path / "notes.txt").write_text("not a photo")
    with pytest.raises(ValueError, match=r"notes\.txt: expected a camera\.json or a photo with Exif"):
        dataset_camera(tmp_path, "notes.txt")


def test_the_camera_setting_of_custom_objects_is_a_path_from_where_you_type_or_fields(tmp_path, monkeypatch):
    from ssd6d.configs import camera_setting

    monkeypatch.chdir(tmp_path)
    assert camera_setting("camera.json") == str(tmp_path / "camera.json")
    assert camera_setting("/abs/photo.jpg") == "/abs/photo.jpg"
    assert camera_setting({"fx": None, "fy": None, "cx": None, "cy": None, "width": None, "height": None}) is None
    assert camera_setting(None) is None
    assert camera_setting({"fx": 500, "fy": 500, "cx": None}) == {"fx": 500, "fy": 500}  # cx named as missing
