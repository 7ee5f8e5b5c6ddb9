"""Background photographs for synthetic scenes.

A user folder of images (MS COCO in the paper) or, by default, the colour and grey photographs that ship
with scikit-image, so that synthesis works with no download. Images are ``(H, W, 3)`` uint8 RGB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}

# scikit-image photographs available offline (no pooch download); grey ones are stacked to RGB.
SKIMAGE_PHOTOS = (
    "astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry", "retina",
    "brick", "grass", "gravel", "camera", "coins", "moon", "clock", "cell", "page", "text",
)


def _as_rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3].astype(np.uint8))


def skimage_photos() -> list[np.ndarray]:
    """The scikit-image photographs of ``SKIMAGE_PHOTOS`` as RGB uint8 arrays."""
    import skimage.data

    return [_as_rgb(getattr(skimage.data, name)()) for name in SKIMAGE_PHOTOS]


class BackgroundPool:
    """Random crops of background photos at random scales.

    ``folder=None`` uses the scikit-image photographs; otherwise every image file below ``folder`` is used,
    read lazily (a COCO folder does not fit in memory).
    """

    def __init__(self, folder: str | Path | None = None, scale_range: tuple[float, float] = (1.0, 2.0)):
        self.scale_range = scale_range
        self.folder = Path(folder).resolve() if folder is not None else None
        if folder is None:
            self._images: list[np.ndarray] | None = skimage_photos()
            self._paths: list[Path] = []
        else:
            folder = Path(folder)
            if not folder.is_dir():
                raise FileNotFoundError(f"background folder {folder} does not exist")
            self._paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._paths:
                raise ValueError(f"background folder {folder} holds no images ({sorted(IMAGE_SUFFIXES)})")
            self._images = None

    def __len__(self) -> int:
        return len(self._images) if self._images is not None else len(self._paths)

    def description(self) -> dict:
        """What the samples depend on, for a resumable writer to compare: the source, its size, the scales."""
        source = str(self.folder) if self.folder is not None else "scikit-image"
        return {"source": source, "images": len(self), "scale_range": list(self.scale_range)}

    def photo(self, index: int) -> np.ndarray:
        """Photo ``index`` as (H, W, 3) uint8 RGB."""
        if self._images is not None:
            return self._images[index]
        with Image.open(self._paths[index]) as im:
            return _as_rgb(np.asarray(im.convert("RGB")))

    def sample(self, rng: np.random.Generator, width: int, height: int) -> np.ndarray:
        """A random photo, scaled so it covers ``width x height`` times a random factor, randomly cropped.

        Returns ``(height, width, 3)`` uint8.
        """
        image = self.photo(int(rng.integers(len(self))))
        h, w = image.shape[:2]
        scale = max(width / w, height / h) * rng.uniform(*self.scale_range)
        new_w, new_h = max(width, round(w * scale)), max(height, round(h * scale))
        resized = np.asarray(Image.fromarray(image).resize((new_w, new_h), Image.BILINEAR))
        x0 = int(rng.integers(new_w - width + 1))
        y0 = int(rng.integers(new_h - height + 1))
        return np.ascontiguousarray(resized[y0 : y0 + height, x0 : x0 + width])


def background_tensor(pool: BackgroundPool, side: int, max_images: int = 256, seed: int = 0) -> torch.Tensor:
    """Up to ``max_images`` photos of ``pool`` (a seeded random choice when it holds more), each centre-cropped
    to a square and resized to ``side``: (P, 3, side, side) uint8, for ``ssd6d.data.compose`` to crop on the
    training device."""
    count = min(len(pool), max_images)
    chosen = np.random.default_rng(seed).permutation(len(pool))[:count] if len(pool) > count else range(count)
    squares = []
    for index in chosen:
        image = pool.photo(int(index))
        h, w = image.shape[:2]
        s = min(h, w)
        y0, x0 = (h - s) // 2, (w - s) // 2
        square = Image.fromarray(image[y0 : y0 + s, x0 : x0 + s]).resize((side, side), Image.BILINEAR)
        squares.append(torch.from_numpy(np.asarray(square).copy()).permute(2, 0, 1))
    return torch.stack(squares)
