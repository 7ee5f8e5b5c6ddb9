"""Cut-outs: pictures of other things, with their own alpha, pasted into composed training scenes as clutter.

A real photo is full of things that are none of the objects: bottles, toys, cables, a keyboard. The composer's
own distractors are flat random shapes filled with background texture, and its backgrounds come from a few
photos, so a network trained on them may take any shaded, object-sized thing for an object. Cut-outs (photos
and drawings of animals, food, tools, vehicles, with a transparent surround) are such things. Any folder of
RGBA PNG pictures works; Debian's ``tuxpaint-stamps-default`` installs about 800 at ``/usr/share/tuxpaint/stamps``.

Every ``HELD_OUT_EVERY``-th picture of the folder (sorted by path) is kept out of training (``split="held_out"``),
for held-out scenes of their own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import Tensor

HELD_OUT_EVERY = 10
MIN_TRANSPARENT = 0.05  # a picture transparent on less of its area than this is no cut-out (a photo, a tile)
MIN_OPAQUE_PIXELS = 16
SPLITS = ("train", "held_out")


def cutout_paths(folder: str | Path, split: str = "train") -> list[Path]:
    """The PNG pictures below ``folder`` of ``split`` ("train" or "held_out"), sorted."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"cut-out folder {folder} does not exist (e.g. `apt-get install "
                                f"tuxpaint-stamps-default` installs /usr/share/tuxpaint/stamps)")
    paths = sorted(folder.rglob("*.png"))
    kept = [p for i, p in enumerate(paths) if (i % HELD_OUT_EVERY == 0) == (split == "held_out")]
    if not kept:
        raise ValueError(f"cut-out folder {folder} holds no PNG picture for split {split!r}")
    return kept


def square_cutout(rgba: np.ndarray, size: int) -> np.ndarray | None:
    """(4, size, size) uint8 of an (H, W, 4) uint8 picture: its opaque part centred in a square, resized, the
    RGB premultiplied by alpha (as the view bank's renders over black are); None when it is no cut-out."""
    opaque = rgba[..., 3] >= 128
    if opaque.mean() > 1 - MIN_TRANSPARENT or opaque.sum() < MIN_OPAQUE_PIXELS:
        return None
    rows, cols = np.nonzero(opaque)
    crop = rgba[rows.min(): rows.max() + 1, cols.min(): cols.max() + 1]
    h, w = crop.shape[:2]
    side = max(h, w)
    square = np.zeros((side, side, 4), np.uint8)
    square[(side - h) // 2: (side - h) // 2 + h, (side - w) // 2: (side - w) // 2 + w] = crop
    # resized premultiplied ("RGBa"), so the transparent surround's colour does not bleed into the edge
    image = Image.fromarray(square, "RGBA").convert("RGBa").resize((size, size), Image.Resampling.LANCZOS)
    return np.asarray(image).transpose(2, 0, 1).copy()


def load_cutouts(folder: str | Path, size: int = 64, max_images: int = 512, split: str = "train",
                 seed: int = 0) -> Tensor:
    """(N, 4, size, size) uint8 cut-outs (``square_cutout``) of at most ``max_images`` pictures of ``split``
    below ``folder``, a random choice (``seed``) when it holds more."""
    paths = cutout_paths(folder, split)
    if len(paths) > max_images:
        chosen = np.random.default_rng(seed).choice(len(paths), max_images, replace=False)
        paths = [paths[i] for i in sorted(chosen)]
    cutouts = []
    for path in paths:
        with Image.open(path) as picture:
            cutout = square_cutout(np.asarray(picture.convert("RGBA")), size)
        if cutout is not None:
            cutouts.append(cutout)
    if not cutouts:
        raise ValueError(f"no picture below {folder} has a transparent surround: none is a cut-out")
    return torch.from_numpy(np.stack(cutouts))
