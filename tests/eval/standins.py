"""Minimal stand-ins with the fields ``evaluate_bop`` reads (ObjectModel, GtInstance, Frame of ``ssd6d.data.bop``),
so the metric tests build inputs without the loader; estimates are ``ssd6d.data.bop.PoseEstimate`` itself (``Est``),
a plain record already."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ssd6d.data.bop import PoseEstimate as Est  # noqa: F401  (the tests import it from here)


@dataclass
class Model:
    mesh: trimesh.Trimesh
    diameter: float
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: tuple = ()


@dataclass
class Gt:
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    visib_fract: float


@dataclass
class Frame:
    scene_id: int
    im_id: int
    K: np.ndarray
    rgb_path: Path | None
    depth_path: Path | None
    instances: tuple = ()
