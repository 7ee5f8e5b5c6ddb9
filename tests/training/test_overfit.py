"""The small network memorises a handful of synthetic LM-O scenes: the whole training path can learn."""

import pytest
import torch
from torch import nn

from ssd6d.data.bop import load_models
from ssd6d.data.dataset import PoseLabeler, SyntheticSceneDataset
from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator
from ssd6d.geometry.views import ViewConfig
from ssd6d.loss import SSD6DLoss
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.training.batches import CollateWithTargets, LoaderBatches, training_loader
from ssd6d.training.distributed import DistributedContext
from ssd6d.training.loop import Trainer, TrainSettings
from ssd6d.training.validation import validate

S, STEPS = 96, 80
VIEWS = ViewConfig(level=1, hemisphere=True, inplane_min_deg=-30.0, inplane_max_deg=30.0, inplane_step_deg=15.0)


# the box pose head ("crop") overfits as well, at twice the cost (slow)
@pytest.mark.parametrize("box_pose", [None, pytest.param("crop", marks=pytest.mark.slow)])
def test_small_model_overfits_four_lmo_scenes(lmo_dir, tmp_path, box_pose):
    models = load_models(lmo_dir, obj_ids=[1, 5])  # ape and can, neither symmetric
    config = SceneConfig(width=128, height=96, max_objects=2, distance_range=(0.3, 0.45), min_visib_pixels=20,
                         views=VIEWS)
    labeler = PoseLabeler(models, VIEWS)  # 25 views x 5 in-plane bins
    generator = SceneGenerator(models, config)
    scenes = SyntheticSceneDataset(generator, labeler, length=4, seed=0, image_size=S)
    samples = [scenes[i] for i in range(len(scenes))]
    assert sum(len(s["labels"]) for s in samples) >= 4

    torch.manual_seed(0)
    architecture = {"backbone": "mobilenetv3_small_100", "num_classes": labeler.num_classes,
                    "num_views": labeler.num_views, "num_inplanes": labeler.num_inplanes, "image_size": S,
                    "box_pose": box_pose}
    model = build_ssd6d(**architecture)
    collate = CollateWithTargets(model.priors(S))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    settings = TrainSettings(steps=STEPS, batch_size=4, num_workers=0, val_every=STEPS, checkpoint_every=STEPS,
                             progress=False)
    context = DistributedContext(0, 1, 0, torch.device("cpu"))
    meta = dict(obj_ids=labeler.obj_ids, image_size=S, K=generator.K.tolist(), width=128, height=96,
                dataset_root=str(lmo_dir), **VIEWS.to_meta())
    trainer = Trainer(model, SSD6DLoss(), optimizer, None, nn.Identity(), LoaderBatches(training_loader(samples, collate, 4)), None,
                      model.priors(S), context, tmp_path, architecture, meta, settings)
    trainer.fit()
    assert (tmp_path / "checkpoints" / "last.pt").is_file()

    metrics = validate(model, [collate(samples)], model.priors(S), SSD6DLoss(), labeler.obj_ids,
                       torch.device("cpu")).metrics
    print({k: round(v, 3) for k, v in metrics.items()})
    assert metrics["val/class_accuracy"] >= 0.9
    views = "val/view_accuracy" if box_pose is None else "val/box_view_accuracy"  # the views the pool is made of
    assert metrics[views] >= 0.9
    assert metrics[views.replace("view", "inplane")] >= 0.9
