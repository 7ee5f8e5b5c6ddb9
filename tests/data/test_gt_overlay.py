"""The LM-O overlay picture: the photo stays as it was outside the rendered objects and is tinted inside."""

import numpy as np
import skimage.io
import skimage.util

from ssd6d.data.gt_overlay import render_lmo_overlay


def test_lmo_overlay_changes_only_object_pixels(lmo_dir):
    photo = skimage.util.img_as_float32(skimage.io.imread(lmo_dir / "test" / "000002" / "rgb" / "000003.png"))
    picture = render_lmo_overlay(lmo_dir)
    assert picture.shape == photo.shape == (480, 640, 3)
    changed = np.abs(picture - photo).max(axis=2) > 1e-6
    # Frame 3 holds 8 objects covering a few percent of the image; nothing else may change.
    assert 0.02 < changed.mean() < 0.25
    x, y, w, h = 376, 226, 60, 91  # BOP bbox_obj of the can (obj 5, mostly visible) in this frame
    assert changed[y : y + h + 1, x : x + w + 1].mean() > 0.5
    assert not changed[:100, :150].any()  # top-left corner: no object there
