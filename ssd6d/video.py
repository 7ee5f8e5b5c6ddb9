"""Video in and out for ``detect``: the frames of a video file or a camera, and the overlaid video written.

Frames are (H, W, 3) uint8 RGB, as every image inside ssd6d; OpenCV decodes and encodes BGR, converted here
only. Frame i of a video is its BOP ``im_id`` i. The video written is MPEG-4 Part 2 (FourCC ``mp4v``), which
the opencv-python-headless wheels encode and decode without any system codec.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
VIDEO_CODEC = "mp4v"
FALLBACK_FPS = 30.0  # the rate written when the source reports none (many cameras report 0)


class CameraNotFoundError(OSError):
    """No camera opens at the index given."""


def is_video_file(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_EXTENSIONS


@dataclass
class VideoSource:
    """An opened video file or camera. ``frame_count``: None for a camera (or a file that does not say)."""

    capture: cv2.VideoCapture
    name: str  # "clip.mp4", "camera 0"
    stem: str  # names the overlaid video: <stem>_poses.mp4
    fps: float
    frame_count: int | None
    live: bool  # a camera: it ends when stopped (Ctrl-C), not at a last frame

    def frames(self) -> Iterator[np.ndarray]:
        """The (H, W, 3) uint8 RGB frames, in order, until the source has no more (then it is released)."""
        while True:
            ok, bgr = self.capture.read()
            if not ok:
                self.capture.release()
                return
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def open_video(source: Path | int) -> VideoSource:
    """A video file (``Path``) or the camera of an index (``int``, as OpenCV numbers them). FileNotFoundError,
    ValueError (a file OpenCV cannot decode) or CameraNotFoundError name the input."""
    if isinstance(source, int):
        with _opencv_quiet():  # its warnings for a missing camera (V4L2, libavdevice) would bury ours
            capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise CameraNotFoundError(
                f"input={source}: no camera {source} could be opened (OpenCV finds none at that index on this "
                "machine); give another index, or input=<a video file, an image or a folder of images>")
        return VideoSource(capture, f"camera {source}", f"camera{source}", _fps(capture), None, live=True)
    if not source.is_file():
        raise FileNotFoundError(f"input {source}: no such video file")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        raise ValueError(f"input {source}: OpenCV cannot decode this video (its {', '.join(VIDEO_EXTENSIONS)} "
                         "files need a codec the opencv-python-headless wheel has, such as mp4v or MJPG)")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    return VideoSource(capture, source.name, source.stem, _fps(capture), count if count > 0 else None, live=False)


@contextmanager
def _opencv_quiet() -> Iterator[None]:
    logging = cv2.utils.logging
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        logging.setLogLevel(level)


def _fps(capture: cv2.VideoCapture) -> float:
    fps = capture.get(cv2.CAP_PROP_FPS)
    return fps if np.isfinite(fps) and fps > 0 else FALLBACK_FPS


class VideoWriter:
    """Writes (H, W, 3) uint8 RGB frames to ``path`` (mp4v) under a temporary name, renamed by ``close()``:
    the video then holds every frame written, also when a run stopped early; no frame, no file. The first
    frame sets the size."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = Path(path), fps
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp{os.getpid()}{self.path.suffix}")  # keeps .mp4
        self.writer: cv2.VideoWriter | None = None
        self.size: tuple[int, int] | None = None
        self.count = 0

    def write(self, rgb: np.ndarray) -> None:
        height, width = rgb.shape[:2]
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.size = (width, height)
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*VIDEO_CODEC), self.fps, self.size)
            if not self.writer.isOpened():
                raise OSError(f"{self.path}: OpenCV cannot write {VIDEO_CODEC} video here")
        if (width, height) != self.size:
            raise ValueError(f"{self.path}: frame {self.count} is {width} x {height}, the video "
                             f"{self.size[0]} x {self.size[1]}")
        self.writer.write(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        self.count += 1

    def close(self) -> Path | None:
        """The finished video's path, None when no frame was written."""
        if self.writer is None:
            return None
        self.writer.release()
        self.writer = None
        os.replace(self.tmp, self.path)
        return self.path
