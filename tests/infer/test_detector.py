"""HypothesisDetector / OutputDecoder / Detections: shapes, box scaling, empty results, symmetric masks, BOP
estimates."""

import numpy as np
import pytest
import torch
import trimesh

from ssd6d.data.bop import object_model_from_mesh, read_results_csv, write_results_csv
from ssd6d.data.dataset import PoseLabeler, make_sample
from ssd6d.data.network_input import resize_to_network_input
from ssd6d.geometry.views import ViewConfig, inplane_angles, view_sphere
from ssd6d.infer import DecoderConfig, Detections, HypothesisDetector, OutputDecoder
from ssd6d.infer.oracle import oracle_outputs
from ssd6d.model.backbone import build_backbone
from ssd6d.model.ssd6d import SSD6D

VIEWS, INPLANES = view_sphere(1), inplane_angles(-10, 10, 10)
K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
FLIP_Z = np.diag([-1.0, -1.0, 1.0, 1.0]).reshape(1, 4, 4)  # 180 deg about z


@pytest.fixture(scope="module")
def objects():
    box = object_model_from_mesh(3, trimesh.creation.box(extents=(0.1, 0.06, 0.04)))
    sym = object_model_from_mesh(
        7, trimesh.creation.box(extents=(0.08, 0.05, 0.03)), symmetries_discrete=FLIP_Z
    )
    return {3: box, 7: sym}


@pytest.fixture(scope="module")
def detector(objects, tmp_path_factory):
    torch.manual_seed(0)
    model = SSD6D(build_backbone("mobilenetv3_small_100"), 2, len(VIEWS), len(INPLANES))
    return HypothesisDetector(
        model,
        [3, 7],
        objects,
        VIEWS,
        INPLANES,
        DecoderConfig(score_threshold=0.0, top_k=5, top_views=3,  # the paper's 3 x 3 pools: 9 hypotheses
                      cache_dir=str(tmp_path_factory.mktemp("tables"))),
        K_default=K,
        image_size=96,
    )


def test_detect_shapes_and_equivalence_to_manual_decoding(detector):
    images = torch.rand(2, 3, 240, 320)
    K_half = K.clone()
    K_half[:2] /= 2
    dets = detector.detect(images, K_half)
    assert [len(d) for d in dets] == [5, 5]
    d = dets[0]
    assert d.pool_R.shape == (5, 9, 3, 3) and d.pool_t.shape == (5, 9, 3) and d.pool_scores.shape == (5, 9)
    assert set(d.obj_ids.tolist()) <= {3, 7} and (d.scores[:-1] >= d.scores[1:]).all()
    resized = resize_to_network_input(images, 96)
    with torch.no_grad():
        manual = detector.decoder.decode(detector.model(resized), K_half, (320, 240))
    assert torch.equal(manual[1].boxes, dets[1].boxes) and torch.equal(manual[1].pool_t, dets[1].pool_t)


def test_detection_resizes_an_image_as_training_samples_do(objects, detector):
    """The same 320 x 240 picture through the training sample and through detection: the same network input."""
    image = torch.rand(3, 240, 320, generator=torch.Generator().manual_seed(1))
    image[:, :40] = 1.0  # saturated rows, where an unclamped resize could step past 1
    labeler = PoseLabeler(objects, ViewConfig(level=1, inplane_min_deg=-10, inplane_max_deg=10, inplane_step_deg=10))
    sample = make_sample(image, K.numpy(), (), labeler, image_size=96)
    assert sample["image"].shape == (3, 96, 96)
    assert torch.equal(detector.network_input(image[None])[0], sample["image"])


def test_threshold_one_gives_empty_detections(objects, detector):
    decoder = detector.decoder
    decoder_none = OutputDecoder(decoder.priors, 96, [3, 7], decoder.tables,
                               config=DecoderConfig(score_threshold=1.0, top_views=3))
    dets = decoder_none.decode(detector.model(torch.rand(1, 3, 96, 96)), K, (640, 480))
    (d,) = dets
    assert len(d) == 0
    assert d.boxes.shape == (0, 4) and d.pool_R.shape == (0, 9, 3, 3) and d.pool_t.shape == (0, 9, 3)
    assert d.to_pose_estimates(1, 2) == []
    empty = Detections.empty(9)
    assert empty.pool_scores.shape == (0, 9) and empty.best_R.shape == (0, 3, 3)


def test_boxes_are_scaled_back_to_the_original_image(detector):
    """An oracle box of (10, 20, 50, 80) network pixels in a 640 x 480 image seen at 96 x 96."""
    decoder = detector.decoder
    gt = {
        "boxes": torch.tensor([[10.0, 20.0, 50.0, 80.0]]),
        "labels": torch.tensor([2]),
        "views": torch.tensor([4]),
        "inplanes": torch.tensor([1]),
    }
    outputs = oracle_outputs(decoder.priors, [gt], 2, len(VIEWS), len(INPLANES))
    decoder_strict = OutputDecoder(decoder.priors, 96, [3, 7], decoder.tables, config=DecoderConfig(score_threshold=0.5))
    (d,) = decoder_strict.decode(outputs, K, (640, 480))
    assert d.obj_ids.tolist() == [7]
    expected = torch.tensor([10 * 640 / 96, 20 * 480 / 96, 50 * 640 / 96, 80 * 480 / 96])
    assert torch.allclose(d.boxes[0], expected, atol=1e-3)
    assert d.best.tolist() == [0] and d.pool_scores[0, 0] > 0.99


def test_symmetric_object_gets_a_view_mask(detector):
    masks = detector.decoder.view_masks
    assert masks[0].all() and 0 < masks[1].sum() < len(VIEWS)


def test_the_decoders_view_masks_are_the_labelers(objects, detector):
    """Decoding and labelling take an object's symmetries from one place: the same (C, V) view masks."""
    labeler = PoseLabeler(objects, ViewConfig(level=1, inplane_min_deg=-10, inplane_max_deg=10, inplane_step_deg=10))
    assert torch.equal(labeler.views, VIEWS.double())
    assert torch.equal(labeler.view_masks(), detector.decoder.view_masks)


def test_pose_estimates_round_trip_through_bop_csv(detector, tmp_path):
    (d,) = detector.detect(torch.rand(1, 3, 480, 640), K)
    estimates = d.to_pose_estimates(scene_id=2, im_id=5, time=0.25)
    assert len(estimates) == len(d)
    path = tmp_path / "results.csv"
    write_results_csv(path, estimates)
    back = read_results_csv(path)
    for e, b, i in zip(estimates, back, range(len(d))):
        assert (b.scene_id, b.im_id, b.obj_id) == (2, 5, int(d.obj_ids[i]))
        assert b.score == pytest.approx(float(d.scores[i]))
        assert np.allclose(b.R, d.pool_R[i, d.best[i]].numpy(), atol=1e-6)
        assert np.allclose(b.t, d.pool_t[i, d.best[i]].numpy(), atol=1e-7)


def test_bad_inputs(objects, detector):
    model = detector.model
    with pytest.raises(ValueError, match="model predicts"):
        HypothesisDetector(model, [3], objects, VIEWS, INPLANES, DecoderConfig(cache_dir=None))
    with pytest.raises(ValueError, match="no object model"):
        HypothesisDetector(model, [3, 9], objects, VIEWS, INPLANES, DecoderConfig(cache_dir=None))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        detector.detect(torch.rand(3, 64, 64))
    with pytest.raises(ValueError, match="batch size"):
        detector.detect(torch.rand(2, 3, 64, 64), K.expand(3, 3, 3))
    with pytest.raises(ValueError, match="shape"):
        Detections(
            torch.zeros(2, 4),
            torch.zeros(2, dtype=torch.long),
            torch.zeros(2),
            torch.zeros(2, 9, 3, 3),
            torch.zeros(2, 9, 3),
            torch.zeros(2, 8),
            torch.zeros(2, dtype=torch.long),
        )


def test_off_axis_correction_is_on_by_default(detector):
    """Networks are trained on ray-relative labels: the decoder and conf/infer/ correct by default."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from ssd6d.configs import CONF_DIR

    assert detector.decoder.config.off_axis is True
    assert OutputDecoder(detector.decoder.priors, 96, [3, 7], detector.decoder.tables).config.off_axis is True
    assert OmegaConf.load(Path(CONF_DIR) / "infer" / "default.yaml").off_axis is True
