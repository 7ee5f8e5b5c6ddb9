"""``python -m ssd6d.detect input=clip.mp4`` (and ``input=<camera index>``): the shipped ``lmo`` checkpoint on a
30-frame clip made from the shipped LM-O frames writes one im_id per frame and an overlaid video of 30 frames,
through the same per-image step as image files; a missing camera is a usage error, named before any work."""

import re
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import ssd6d
from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import read_results_csv
from ssd6d.detect import detect, main, typed_keys

SHIPPED_FRAMES = Path(ssd6d.__file__).parent / "assets" / "lmo_frames" / "test" / "000002" / "rgb"
SIZE = (320, 240)  # half of LM-O's 640 x 480: the checkpoint's K scales to it by 0.5 in x and y alike
FRAMES = 30


def run(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("detect", overrides=list(overrides))
    return detect(cfg, typed_keys(overrides))  # as the command line does


def read_all(path: Path) -> list[np.ndarray]:
    """Every frame OpenCV decodes (BGR), counted by reading, not by the container's frame count."""
    capture, frames = cv2.VideoCapture(str(path)), []
    while (frame := capture.read())[0]:
        frames.append(frame[1])
    return frames


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """The three shipped frames, in turn, as a 30-frame 10 fps mp4v clip."""
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    images = [cv2.resize(cv2.imread(str(p)), SIZE, interpolation=cv2.INTER_AREA)
              for p in sorted(SHIPPED_FRAMES.glob("*.png"))]
    assert len(images) == 3
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, SIZE)
    for i in range(FRAMES):
        writer.write(images[i % 3])
    writer.release()
    return path


def test_a_clip_gives_one_im_id_per_frame_and_an_overlaid_video_of_every_frame(clip, tmp_path, capsys):
    # refine=none and two detections a frame keep it short (about 0.6 s a frame on one busy core)
    out = tmp_path / "video"
    csv = run("checkpoint=lmo", f"input={clip}", f"out_dir={out}", "refine=none", "infer.top_k=2", "threads=1")
    estimates = read_results_csv(csv)
    assert sorted({e.im_id for e in estimates}) == list(range(FRAMES))  # every frame found something
    assert {e.scene_id for e in estimates} == {0} and all(np.isfinite(e.t).all() and e.t[2] > 0 for e in estimates)
    overlaid = read_all(out / "clip_poses.mp4")
    assert len(overlaid) == FRAMES and overlaid[0].shape == (SIZE[1], SIZE[0], 3)
    decoded = read_all(clip)
    assert np.abs(overlaid[0].astype(int) - decoded[0]).mean() > 2  # drawn on, not a copy
    printed = capsys.readouterr().out
    assert f"overlaid video of {FRAMES} frame(s)" in printed
    fps = float(re.search(rf"{FRAMES} frame\(s\) in [\d.]+ s: ([\d.]+) frames/s", printed).group(1))
    assert fps > 0
    print(f"clip of {FRAMES} {SIZE[0]} x {SIZE[1]} frames: {fps} frames/s", file=sys.stderr)

    # The same decoded frames as PNG files give the same poses: the video goes through the images' step.
    images = tmp_path / "images"
    images.mkdir()
    for i in range(3):
        cv2.imwrite(str(images / f"{i:06d}.png"), decoded[i])
    from_images = read_results_csv(run("checkpoint=lmo", f"input={images}", f"out_dir={tmp_path / 'images_out'}",
                                       "refine=none", "infer.top_k=2", "threads=1", "overlays=false"))
    first = [e for e in estimates if e.im_id < 3]
    assert [(e.im_id, e.obj_id) for e in from_images] == [(e.im_id, e.obj_id) for e in first]
    np.testing.assert_allclose([e.t for e in from_images], [e.t for e in first], atol=1e-6)
    np.testing.assert_allclose([e.R for e in from_images], [e.R for e in first], atol=1e-6)


def test_a_camera_index_without_a_camera_is_named_before_any_work(tmp_path, monkeypatch):
    # No machine this runs on has a camera 97; the checkpoint does not exist: the camera is looked at first.
    monkeypatch.setattr(sys, "argv", ["detect", "checkpoint=missing.pt", "input=97", f"out_dir={tmp_path}"])
    with pytest.raises(SystemExit) as stop:
        main()
    message = str(stop.value.code)  # what Python prints, alone, for a SystemExit with a message
    assert message.startswith("error: input=97: no camera 97 could be opened")
    assert "input=<a video file, an image or a folder of images>" in message
