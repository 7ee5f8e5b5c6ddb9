"""``python -m ssd6d.evaluate``: score a BOP results CSV (and the 2D detections that go with it, when given)
on a BOP dataset (see conf/evaluate.yaml).

Prints the per-object tables and writes them, metrics.json and the plots to ``out_dir``
(``ssd6d.eval.report``); the note under the BOP table names where the targets came from (the dataset's
test_targets_bop19.json, or made from the ground truth, with a warning when the file is missing). With
``detections=`` it also reports COCO-style detection AP (AP@[.5:.95], AP50, AP75 by pycocotools, as BOP's 2D
detection task: ``ssd6d.eval.coco``). Detection boxes that are not boxes of their image stop it; repeated rows
are reported. Returns the BOP AR (mean of the computed recalls) for sweeps.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from ssd6d.configs import CONF_DIR
from ssd6d.eval.report import write_report


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="evaluate")
def main(cfg: DictConfig) -> float:
    report = write_report(
        to_absolute_path(cfg.dataset_root), to_absolute_path(cfg.results), to_absolute_path(cfg.out_dir),
        split=cfg.split, models_subdir=cfg.models_subdir, targets=cfg.targets,
        detections=to_absolute_path(cfg.detections) if cfg.detections else None, coco_boxes=cfg.coco_boxes,
    )
    print(report["markdown"])
    print(f"report: {Path(to_absolute_path(cfg.out_dir)).resolve()}")
    return report["bop"]["AR"]


if __name__ == "__main__":
    main()
