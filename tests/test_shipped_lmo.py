"""The shipped LM-O checkpoint (``checkpoint=lmo``, trained by ``+exp=lmo_cpu`` on renders only) on the 20 real
frames of the LM-O slice (SSD6D_LMO_DIR), network poses (refine=none, about 1.2 min) and refined ones (refine=rgb
with the default 12 x 3 pools, about 4.5 min) scored by BOP'19 rules: floors a
little under what it scored (docs/lmo_cpu.md), so a change that loses real-photo accuracy in detection,
decoding, refinement or verification fails here."""

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ssd6d import pipeline
from ssd6d.configs import CONF_DIR
from ssd6d.infer import DecoderConfig
from ssd6d.model.checkpoint import complete_model_config, read_checkpoint, resolve_checkpoint
from ssd6d.refine import RefineConfig

# docs/lmo_cpu.md: with its stored decoding (floor 0.1, 2 per object, top 20) the shipped file (2026-12-20: whole
# boxes, occlusion, a box pose head per object that also corrects the box, 4000 steps) scored F1 0.581, AR_MSPD
# 0.216, AR_MSSD 0.042 on the slice (refine=none) and, with its stored refinement (depth prior 0.3 m, the verified
# depth search +-15 %, detections rescored by verification), F1 0.611, AR_MSPD 0.297, AR_MSSD 0.130 (refine=rgb);
# since 2026-12-23 the chosen poses are polished on sharper edges (refine.polish): 0.611 / 0.307 / 0.165;
# the one before it (the SSD heads' views) 0.542 / 0.151 / 0.015 and 0.582 / 0.282 / 0.123.
# 2026-12-24, retrained with the box correction from a branch of its own: rgb 0.611 / 0.320 / 0.189, none
# 0.579 / 0.171 / 0.018 (the network's top hypothesis fell on these frames, not on the held-out synthetic ones);
# with the box fit reading box sides at the image's edge as cut there (same day): rgb 0.607 / 0.320 / 0.189;
# with the refinement's prior along the viewing ray and the depth searches off (same day): 0.610 / 0.317 / 0.206;
# and its rotation sigma 1 rad instead of 0.3: 0.603 / 0.359 / 0.240
FLOORS = {"none": {"F1": 0.55, "AR_MSPD": 0.15, "AR_MSSD": 0.012},
          "rgb": {"F1": 0.58, "AR_MSPD": 0.33, "AR_MSSD": 0.220}}


def test_shipped_checkpoint_is_self_contained_and_small():
    path = resolve_checkpoint("lmo")
    assert path.stat().st_size < 50e6
    payload = read_checkpoint(path)
    assert payload["meta"]["obj_ids"] == [1, 5, 6, 8, 9, 10, 11, 12] and payload["meta"]["tiles"] == 3
    decoder = payload["extra"]["inference"]["decoder"]
    assert (decoder["score_threshold"], decoder["max_per_class"], decoder["top_k"]) == (0.1, 2, 20)
    refine = payload["extra"]["inference"]["refine"]
    assert tuple(refine["rgb"]["prior_sigma"]) == (1.0, 1.0, 1.0, 0.05, 0.05, 0.3) and refine["rescore"]
    assert refine["depth_search"] == 0.0 and refine["polish"]["depth_search"] == 0.0
    assert refine["polish"]["n_rounds"] == 4
    assert [entry["name"] for entry in payload["objects"]] == ["ape", "can", "cat", "driller", "duck", "eggbox",
                                                                "glue", "holepuncher"]


def test_the_recipe_tests_with_the_settings_the_checkpoint_ships_with():
    """+exp=lmo_cpu's infer and refine groups (and its view decision) are what lmo.pt stores: a retrained
    checkpoint ships the same."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["+exp=lmo_cpu", "data.root=/nowhere"])
    payload = read_checkpoint(resolve_checkpoint("lmo"))
    stored = payload["extra"]["inference"]
    assert payload["model_config"].get("box_pose") == cfg.model.box_pose  # where the pool's views come from
    assert complete_model_config(payload["model_config"])["box_refine_features"] == cfg.model.box_refine_features
    assert DecoderConfig.of(OmegaConf.to_container(cfg.infer, resolve=True)) == DecoderConfig.of(stored["decoder"])
    assert RefineConfig.of(OmegaConf.to_container(cfg.refine, resolve=True)) == RefineConfig.of(stored["refine"])


@pytest.mark.slow
@pytest.mark.parametrize("refine", sorted(FLOORS))
def test_shipped_checkpoint_on_the_real_frames(lmo_dir, tmp_path, refine):
    # the decoding and refinement stored in the checkpoint (conf/exp/lmo_cpu.yaml's infer and refine)
    stored = read_checkpoint(resolve_checkpoint("lmo"))["extra"]["inference"]["refine"]
    report = pipeline.test_checkpoint("lmo", lmo_dir, tmp_path, None, "test", dict(stored, mode=refine),
                                      overlays=False)
    f1 = np.mean([row["F1"] for row in report["paper"].values()])
    scores = {"F1": f1, "AR_MSPD": report["bop"]["AR_MSPD"], "AR_MSSD": report["bop"]["AR_MSSD"]}
    print(scores)
    for name, floor in FLOORS[refine].items():
        assert scores[name] >= floor, f"{name} {scores[name]:.3f} below its floor {floor}"
