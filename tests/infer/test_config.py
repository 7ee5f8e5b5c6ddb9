"""The decoder and view settings: one dataclass each, backed by exactly one conf group with the same defaults."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from ssd6d.configs import CONF_DIR
from ssd6d.geometry.views import ViewConfig
from ssd6d.infer import DecoderConfig


def group_defaults(path: str) -> dict:
    """A conf group's settings, its ``${paths.cache_dir}`` resolved with conf/paths/'s default."""
    group = OmegaConf.create({"paths": OmegaConf.load(Path(CONF_DIR) / "paths/default.yaml"),
                              "group": OmegaConf.load(Path(CONF_DIR) / path)})
    return OmegaConf.to_container(group, resolve=True)["group"]


def test_conf_infer_lists_every_decoder_setting_with_its_default():
    yaml = group_defaults("infer/default.yaml")
    assert yaml == asdict(DecoderConfig())


def test_conf_views_lists_every_view_setting_with_its_default():
    assert group_defaults("views/default.yaml") == asdict(ViewConfig())


def test_decoder_config_from_a_partial_mapping_and_bad_values():
    config = DecoderConfig.of({"score_threshold": [0.3, 0.4], "top_k": 20}, off_axis=False)
    assert config == DecoderConfig(score_threshold=(0.3, 0.4), top_k=20, off_axis=False)
    assert DecoderConfig.of(config) == config and DecoderConfig.of(None) == DecoderConfig()
    with pytest.raises(TypeError, match=r"unknown decoder settings \['top_kk'\]"):
        DecoderConfig.of({"top_kk": 3})
    with pytest.raises(ValueError, match="nms_iou"):
        DecoderConfig(nms_iou=0.0)
    with pytest.raises(ValueError, match="z_ref"):
        DecoderConfig(z_ref=-0.5)


def test_view_config_round_trips_through_checkpoint_meta():
    views = ViewConfig(level=1, hemisphere=False, inplane_min_deg=-30.0, inplane_max_deg=30.0, inplane_step_deg=15.0)
    meta = views.to_meta()
    assert meta == {"view_level": 1, "hemisphere": False, "inplane_min_deg": -30.0, "inplane_max_deg": 30.0,
                    "inplane_step_deg": 15.0}
    assert ViewConfig.from_meta(meta) == views
    assert len(views.views()) == 42 and len(views.inplanes()) == 5  # level 1: 42 vertices, full sphere
    assert len(ViewConfig().views()) == 337 and len(ViewConfig().inplanes()) == 19
    with pytest.raises(ValueError, match="whole number"):
        ViewConfig(inplane_step_deg=7.0)
