"""The input checks every door shares (``ssd6d.inputs``, ``ssd6d.io.read_camera_json``): what they accept comes
back in the package's conventions, what they refuse is named with what to do."""

import json
import os

import cv2
import numpy as np
import pytest
import torch

from ssd6d.inputs import (
    MIN_IMAGE_SIDE,
    check_writable_folder,
    checked_depth,
    checked_image,
    checked_intrinsics,
)
from ssd6d.io import read_camera_json


@pytest.fixture
def rgb():
    return np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)


def test_a_uint8_tensor_is_read_as_0_to_255_and_a_float_one_as_0_to_1(rgb, tmp_path):
    as_uint8 = torch.from_numpy(rgb).permute(2, 0, 1)  # as torchvision.io.read_image gives it
    np.testing.assert_array_equal(checked_image(as_uint8), rgb)
    np.testing.assert_array_equal(checked_image(as_uint8.float() / 255), rgb)
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(checked_image(tmp_path / "a.png"), rgb)
    with pytest.raises(ValueError, match=r"must be finite and in \[0, 1\], got \[0, 255\].*divide by 255"):
        checked_image(as_uint8.float())
    with pytest.raises(ValueError, match=r"must be \(3, H, W\), got \(40, 50, 3\)"):
        checked_image(torch.from_numpy(rgb))
    with pytest.raises(ValueError, match="uint8 .* or floating point"):
        checked_image(as_uint8.long())


@pytest.mark.parametrize("shape", [(1, 1, 3), (0, 0, 3), (MIN_IMAGE_SIDE - 1, 64, 3)])
def test_an_image_too_small_to_hold_an_object_names_the_minimum(shape):
    with pytest.raises(ValueError, match=f"at least {MIN_IMAGE_SIDE} x {MIN_IMAGE_SIDE} is needed"):
        checked_image(np.zeros(shape, np.uint8))
    with pytest.raises(ValueError, match="at least"):
        checked_image(torch.zeros(shape[2], *shape[:2], dtype=torch.uint8))
    assert checked_image(np.zeros((MIN_IMAGE_SIDE, MIN_IMAGE_SIDE, 3), np.uint8)).shape == (16, 16, 3)


def test_depth_must_be_the_images_size_in_metres():
    metres = np.full((48, 64), 0.8)
    metres[0, 0] = 0.0  # no reading: allowed
    checked = checked_depth(metres, (64, 48))
    assert checked.dtype == torch.float64 and checked.shape == (48, 64) and float(checked[1, 1]) == 0.8
    assert torch.equal(checked_depth(torch.from_numpy(metres).float(), (64, 48)), checked.float().double())
    with pytest.raises(ValueError, match=r"depth is 32 x 24, the image 64 x 48; give \(H, W\) = \(48, 64\)"):
        checked_depth(np.full((24, 32), 0.8), (64, 48))
    with pytest.raises(ValueError, match="depth is 48 x 64, the image 64 x 48"):
        checked_depth(metres.T, (64, 48))  # transposed
    with pytest.raises(ValueError, match=r"median depth is 800, more than 20 m: millimetres"):
        checked_depth(metres * 1000, (64, 48))
    bad = metres.copy()
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite or negative.*use 0 where there is no reading"):
        checked_depth(bad, (64, 48))
    assert checked_depth(np.full((48, 64), 19.0), (64, 48)).max() == 19.0  # far, but plausible metres


def test_k_must_be_numbers_with_positive_focal_lengths():
    K = [[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]]
    np.testing.assert_array_equal(checked_intrinsics(K), np.asarray(K))
    with pytest.raises(ValueError, match="K: K must be a .3, 3. matrix of numbers"):
        checked_intrinsics([["500", "x", 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="fx = -500, fy = 500 must be positive"):
        checked_intrinsics(np.diag([-500.0, 500.0, 1.0]))
    with pytest.raises(ValueError, match=r"finite \(3, 3\) matrix, got shape \(2, 2\)"):
        checked_intrinsics(np.eye(2))


def test_a_camera_json_names_the_file_and_the_key_that_is_not_a_number(tmp_path):
    camera = tmp_path / "camera.json"
    good = {"fx": 500.0, "fy": 500, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    camera.write_text(json.dumps(good))
    K, width, height = read_camera_json(camera)
    assert (K[0, 0], K[1, 1], K[0, 2], width, height) == (500.0, 500.0, 320.0, 640, 480)
    camera.write_text(json.dumps(dict(good, fx="500")))
    with pytest.raises(ValueError, match=r"camera.json: fx must be a number \(pixels\), got '500'"):
        read_camera_json(camera)
    camera.write_text(json.dumps(dict(good, fy=-1.0)))
    with pytest.raises(ValueError, match="camera.json: fx, fy must be positive"):
        read_camera_json(camera)
    camera.write_text(json.dumps({k: v for k, v in good.items() if k != "cy"}))
    with pytest.raises(ValueError, match="camera.json: the key 'cy' is missing"):
        read_camera_json(camera)
    camera.write_text("[1, 2]")
    with pytest.raises(ValueError, match="camera.json: expected a BOP camera.json"):
        read_camera_json(camera)


def test_an_output_folder_that_cannot_be_made_is_named(tmp_path):
    (tmp_path / "a_file").write_text("")
    with pytest.raises(ValueError, match=r"out_dir=.*a_file/run: cannot create the output folder"):
        check_writable_folder(tmp_path / "a_file" / "run")
    assert check_writable_folder(tmp_path / "new" / "run").is_dir()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders: chmod blocks nothing")
def test_a_read_only_output_folder_is_refused(tmp_path):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(ValueError, match="locked: the output folder is not writable"):
            check_writable_folder(folder)
    finally:
        folder.chmod(0o755)
