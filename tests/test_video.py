"""Video in and out (``ssd6d.video``): frames written as RGB come back as RGB, counted and sized, through OpenCV's
own reader as well; a missing camera or an unreadable file is named."""

import cv2
import numpy as np
import pytest

from ssd6d.video import CameraNotFoundError, VideoWriter, open_video

COLOURS = [(230, 20, 20), (20, 230, 20), (20, 20, 230)]  # red, green, blue frames (RGB)


def _write_clip(path, count=6, size=(96, 64), fps=12.0):
    writer = VideoWriter(path, fps)
    for i in range(count):
        writer.write(np.full((size[1], size[0], 3), COLOURS[i % 3], np.uint8))
    return writer.close()


def test_frames_written_as_rgb_are_read_back_as_rgb_with_their_count_size_and_rate(tmp_path):
    path = _write_clip(tmp_path / "clip.mp4")
    assert path == tmp_path / "clip.mp4" and [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]  # no temp left
    video = open_video(path)
    assert (video.name, video.stem, video.frame_count, video.fps, video.live) == ("clip.mp4", "clip", 6, 12.0, False)
    frames = list(video.frames())
    assert len(frames) == 6 and all(f.shape == (64, 96, 3) and f.dtype == np.uint8 for f in frames)
    for i, frame in enumerate(frames):  # mp4v is lossy: each frame's mean within a few levels of its colour
        np.testing.assert_allclose(frame.reshape(-1, 3).mean(0), COLOURS[i % 3], atol=8)
    # OpenCV's own reader, the reference, sees BGR: the first (red) frame's last channel is the bright one
    capture = cv2.VideoCapture(str(path))
    ok, bgr = capture.read()
    assert ok and bgr[..., 2].mean() > 200 and bgr[..., 0].mean() < 40
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 6


def test_a_frame_of_another_size_is_refused_and_no_frame_writes_no_file(tmp_path):
    writer = VideoWriter(tmp_path / "clip.mp4", 10.0)
    writer.write(np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(ValueError, match=r"clip.mp4: frame 1 is 48 x 32, the video 96 x 64"):
        writer.write(np.zeros((32, 48, 3), np.uint8))
    assert writer.close() == tmp_path / "clip.mp4"
    assert VideoWriter(tmp_path / "empty.mp4", 10.0).close() is None and not (tmp_path / "empty.mp4").exists()


def test_a_missing_camera_a_missing_file_and_an_undecodable_one_are_named(tmp_path):
    with pytest.raises(CameraNotFoundError, match=r"input=97: no camera 97 could be opened"):
        open_video(97)  # no machine this runs on has 98 cameras
    with pytest.raises(FileNotFoundError, match=r"nothere.mp4: no such video file"):
        open_video(tmp_path / "nothere.mp4")
    (tmp_path / "text.mp4").write_text("not a video")
    with pytest.raises(ValueError, match=r"text.mp4: OpenCV cannot decode this video"):
        open_video(tmp_path / "text.mp4")
