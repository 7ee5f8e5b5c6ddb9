"""``python -m ssd6d.diagnose``: the stage report of a checkpoint on a BOP split with ground truth (see
conf/diagnose.yaml and ``ssd6d.eval.stages``): where accuracy is lost, between detection, the network's top
pose, the pool's best, the chosen pose and the refined pool's best.

Decoding and refinement are chosen as ``ssd6d.detect`` chooses them (``run_settings``), so the report
describes what ``detect`` outputs. Returns the approx. AR_MSSD of the chosen poses (for sweeps).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import load_frames, load_models
from ssd6d.detect import run_settings, typed_keys
from ssd6d.eval.report import dataset_targets, evaluation_models
from ssd6d.eval.stages import approx_ar, write_stage_report
from ssd6d.io import atomic_path
from ssd6d.pipeline import LoadedCheckpoint, StageGatherer, build_detector, detect_frames
from ssd6d.refine import RefineConfig


def diagnose(cfg: DictConfig, typed: set[str] = frozenset()) -> dict:
    """Run the stage report of ``cfg`` (conf/diagnose.yaml); ``typed`` as for ``ssd6d.detect.detect``.
    Returns ``{"records": [TargetStages], "markdown": str, "out_dir": Path}``."""
    root = Path(to_absolute_path(cfg.dataset_root))
    if not root.is_dir():
        raise FileNotFoundError(f"dataset_root {root} does not exist")
    checkpoint = LoadedCheckpoint.read(cfg.checkpoint, cfg.device, base_dir=to_absolute_path("."))
    infer, refine, source = run_settings(cfg, checkpoint, typed)
    refine = RefineConfig.of(refine)
    models_root = root if (root / "models").is_dir() else None  # else the checkpoint's own meshes
    detector, meta, models = build_detector(checkpoint, infer, models_root, device=cfg.device)
    eval_models = load_models(root, cfg.models_subdir or evaluation_models(root))
    frames = load_frames(root, cfg.split)
    targets = [t for t in dataset_targets(root, frames) if t["obj_id"] in models]
    if cfg.max_images:
        images = sorted({(t["scene_id"], t["im_id"]) for t in targets})[: int(cfg.max_images)]
        targets = [t for t in targets if (t["scene_id"], t["im_id"]) in set(images)]
    print(f"decoding (score >= {infer['score_threshold']}, top {infer['top_k']}) and refinement ({refine.mode}) "
          f"from {source}; {len(targets)} targets")
    stages = StageGatherer(targets, eval_models)
    images = {(t["scene_id"], t["im_id"]) for t in targets}
    detect_frames(detector, models, [f for f in frames if (f.scene_id, f.im_id) in images], refine, stages=stages)
    records, out_dir = stages.records, Path(to_absolute_path(cfg.out_dir))
    markdown = write_stage_report(records, out_dir, meta.get("names"), f"{checkpoint.path.name}, refine={refine.mode}")
    with atomic_path(out_dir / "pools.pt") as tmp:
        torch.save(stages.pools, tmp)
    print(markdown)
    print(f"report: {out_dir}")
    return {"records": records, "markdown": markdown, "out_dir": out_dir}


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="diagnose")
def main(cfg: DictConfig) -> float:
    records = diagnose(cfg, typed_keys(HydraConfig.get().overrides.task))["records"]
    return approx_ar(records, "mssd", "chosen")


if __name__ == "__main__":
    main()
