"""Tiled detection: the grid, tile intrinsics (a crop keeps the camera), the merge across tiles."""

from dataclasses import replace

import pytest
import torch

from ssd6d.geometry.camera import project_points
from ssd6d.infer import DecoderConfig, Detections, HypothesisDetector, OutputDecoder
from ssd6d.infer.decode import BoxDetections
from ssd6d.infer.oracle import oracle_outputs
from ssd6d.infer.tiles import merge_tiles, premerge, tile_intrinsics, tile_windows

from .test_detector import INPLANES, VIEWS, K, detector, objects  # noqa: F401  (fixtures)


def test_windows_are_one_size_overlap_by_half_and_cover_the_image():
    windows = tile_windows(640, 480, 3)
    assert windows.shape == (9, 4)
    assert ((windows[:, 2:] - windows[:, :2]) == torch.tensor([320, 240])).all()
    assert windows[:, 0].unique().tolist() == [0, 160, 320] and windows[:, 1].unique().tolist() == [0, 120, 240]
    odd = tile_windows(641, 481, 2)  # sides that do not divide: still one size, ending at the border
    assert len(set(map(tuple, (odd[:, 2:] - odd[:, :2]).tolist()))) == 1
    assert odd[:, 2].max() == 641 and odd[:, 3].max() == 481 and odd[:, :2].min() == 0
    assert tile_windows(64, 48, 1).tolist() == [[0, 0, 64, 48]]
    with pytest.raises(ValueError, match="at least one"):
        tile_windows(64, 48, 0)


def test_a_tile_sees_the_scene_point_where_the_crop_shows_it():
    windows = tile_windows(640, 480, 3)
    K_tiles = tile_intrinsics(K[None], windows)[0]  # (9, 3, 3)
    point = torch.tensor([[[0.05, -0.03, 0.8]]])
    in_image = project_points(point, K)[0, 0]
    for window, K_tile in zip(windows, K_tiles):
        assert torch.allclose(project_points(point, K_tile)[0, 0], in_image - window[:2].float(), atol=1e-4)


def detections(boxes, scores, obj_id=3, pool=9):
    n = len(boxes)
    return Detections(torch.tensor(boxes, dtype=torch.float32), torch.full((n,), obj_id), torch.tensor(scores),
                      torch.eye(3).expand(n, pool, 3, 3).clone(), torch.rand(n, pool, 3), torch.rand(n, pool),
                      torch.zeros(n, dtype=torch.long))


def test_merge_drops_cut_objects_and_keeps_one_of_each_duplicate():
    windows = torch.tensor([[0, 0, 320, 240], [160, 0, 480, 240]])  # two tiles of a 480 x 240 image
    left = detections([[100, 100, 150, 150],   # whole, only in the left tile (cut at the right one's edge)
                       [280, 100, 320, 150],   # cut by the left tile's inner edge: dropped
                       [0, 50, 30, 90],        # at the image's own border: kept
                       [200, 100, 250, 150]],  # whole in both tiles
                      [0.9, 0.95, 0.5, 0.6])
    right = detections([[-60, 100, -10, 150],  # the first object, beyond the right tile's inner edge: dropped
                        [120, 100, 190, 150],  # the cut object, whole here
                        [40, 101, 90, 151]],   # the shared one again, a better score
                       [0.4, 0.8, 0.7])
    merged = merge_tiles([left, right], windows, (480, 240), nms_iou=0.45, top_k=10)
    assert merged.boxes.tolist() == [[100, 100, 150, 150], [280, 100, 350, 150], [200, 101, 250, 151],
                                     [0, 50, 30, 90]]
    assert merged.scores.tolist() == pytest.approx([0.9, 0.8, 0.7, 0.5])
    assert torch.equal(merged.pool_t[2], right.pool_t[2])  # the kept duplicate brings its own pool
    assert len(merge_tiles([left, right], windows, (480, 240), nms_iou=0.45, top_k=2)) == 2
    other = replace(right, obj_ids=torch.full((3,), 5))  # the same boxes of another object: no NMS between
    capped = merge_tiles([left, other], windows, (480, 240), nms_iou=0.45, top_k=10, max_per_class=2)
    assert capped.obj_ids.tolist() == [3, 5, 5, 3]
    assert capped.scores.tolist() == pytest.approx([0.9, 0.8, 0.7, 0.6])


def test_the_premerge_keeps_each_images_best_of_each_object_by_score_alone():
    """Two images of two tiles each in one batch: per image and object the 4 x max_per_class best, wherever
    their boxes lie (no NMS or edge rule before the boxes are corrected); None keeps all."""
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.95, 0.85, 0.75])
    tiles = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 3, 3])  # tiles 0, 1: the first image; 2, 3: the second
    labels = torch.tensor([0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0])
    same = torch.zeros(12, 4)  # one box for all: a premerge by boxes would keep one of each object
    batch = BoxDetections(tiles, torch.zeros(12, dtype=torch.long), labels, scores, same)
    kept = premerge(batch, 2, 1)
    assert kept.tolist() == [0, 1, 2, 3, 5, 6, 9, 10, 11]  # class 0 of image 0: its 4 best; class 1 and image 1: all
    assert premerge(batch, 2, None).tolist() == list(range(12))
    assert premerge(batch, 4, 1).tolist() == [0, 1, 5, 6, 9, 10]  # all four tiles one image: 0.95, 0.9, 0.85, 0.8


def test_a_box_decoded_in_a_tile_gives_the_pose_of_the_same_box_in_the_whole_image(detector):  # noqa: F811
    """96 x 96 network input: the tile (96, 96)-(192, 192) at 1 px per network pixel, the whole 192 x 192
    image at 2; one object box of both gives the same camera-frame pose."""
    decoder = detector.decoder
    strict = OutputDecoder(decoder.priors, 96, [3, 7], decoder.tables, config=DecoderConfig(score_threshold=0.5))

    def decode(box, K_image, size):
        gt = {"boxes": torch.tensor([box]), "labels": torch.tensor([1]), "views": torch.tensor([4]),
              "inplanes": torch.tensor([1])}
        (d,) = strict.decode(oracle_outputs(decoder.priors, [gt], 2, len(VIEWS), len(INPLANES)), K_image, size)
        return d

    K_image = torch.tensor([[200.0, 0.0, 90.0], [0.0, 200.0, 100.0], [0.0, 0.0, 1.0]])
    whole = decode([53.0, 58.0, 73.0, 88.0], K_image, (192, 192))
    (K_tile,) = tile_intrinsics(K_image[None], torch.tensor([[96, 96, 192, 192]]))[0]
    tile = decode([10.0, 20.0, 50.0, 80.0], K_tile, (96, 96))
    assert torch.allclose(whole.boxes, tile.boxes + 96)
    assert torch.allclose(whole.best_R, tile.best_R, atol=1e-5)
    assert torch.allclose(whole.best_t, tile.best_t, atol=1e-4)


def test_tiled_detection_returns_image_boxes(objects, detector, tmp_path):  # noqa: F811
    tiled = HypothesisDetector(detector.model, [3, 7], objects, VIEWS, INPLANES,
                     DecoderConfig(score_threshold=0.0, top_k=5, top_views=3, cache_dir=str(tmp_path)),
                     K_default=K, image_size=96, tiles=3)
    images = torch.rand(2, 3, 480, 640)
    dets = tiled.detect(images)
    assert [len(d) for d in dets] == [5, 5]
    for d in dets:
        assert (d.scores[:-1] >= d.scores[1:]).all() and d.pool_t.shape == (5, 9, 3)
        assert (d.boxes[:, 2] > 0).all() and (d.boxes[:, 0] < 640).all()
    with pytest.raises(ValueError, match="batch size"):
        tiled.detect(images, K.expand(3, 3, 3))
    with pytest.raises(ValueError, match="tiles >= 1"):
        HypothesisDetector(detector.model, [3, 7], objects, VIEWS, INPLANES, tiles=0)
