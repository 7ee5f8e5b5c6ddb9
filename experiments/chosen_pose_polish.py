"""Where the chosen pose loses, and the polish of it (``refine.polish``), offline from ``diagnose``'s stored pools.

    python -m ssd6d.diagnose checkpoint=lmo dataset_root=<synthetic set> out_dir=runs/cmp/clutter_stored
    python experiments/chosen_pose_polish.py failures runs/cmp/clutter_stored <synthetic set>
    python experiments/chosen_pose_polish.py sweep runs/cmp/clutter_stored <synthetic set> 141   # its target count

``failures``: per detection matched to a target, approx. AR_MSSD of the chosen pose and of the refined pool's best,
as they are and with every pose put at the true depth along its own ray; how many chosen poses are off by more
than 0.2 d while the pool holds one within, and the median |log z / z_gt|. ``sweep``: approx. AR_MSSD over the
targets of the chosen poses polished with several settings (``ssd6d.refine.select.polished``). Settings are
chosen on synthetic sets only; the real frames are measured after.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from train_comparator import _frames_and_pools, _matched_gt

from ssd6d.data.bop.models import load_models
from ssd6d.eval.bop_errors import mssd
from ssd6d.eval.report import evaluation_models
from ssd6d.eval.stages import StageObject
from ssd6d.pipeline import LoadedCheckpoint, refine_templates, starting_refine
from ssd6d.refine.config import PolishConfig, RefineConfig
from ssd6d.refine.select import polished

THRESHOLDS = np.arange(0.05, 0.51, 0.05)
SWEEP = {
    "depth +-5 % / 0.5 %, sigma 1.0, full magnitude 0.05": PolishConfig(0.05, 0.005, 1.0, 0.05, n_rounds=0),
    "depth +-5 %, sigma 2.0": PolishConfig(0.05, 0.005, 2.0, n_rounds=0),
    "depth +-5 %, sigma 1.0": PolishConfig(0.05, 0.005, 1.0, n_rounds=0),
    "depth +-5 %, sigma 0.5": PolishConfig(0.05, 0.005, 0.5, n_rounds=0),
    "depth +-3 % / 0.25 %, sigma 0.5": PolishConfig(0.03, 0.0025, 0.5, n_rounds=0),
    "depth +-8 % / 0.5 %, sigma 0.5": PolishConfig(0.08, n_rounds=0),
    "depth +-8 %, then 4 rounds (6, 3) px, robust (3, 1.5)": PolishConfig(0.08, n_rounds=4),
    "depth +-8 %, then 3 rounds (4, 2) px, robust (2, 1)": PolishConfig(0.08, n_rounds=3, search_radius=(4, 2),
                                                                       robust_scale=(2.0, 1.0)),
}


def _ar(errors) -> float:
    return float((np.asarray(errors)[:, None] < THRESHOLDS).mean())


def _setup(root):
    models = load_models(root)
    objects = {i: StageObject.of(m) for i, m in load_models(root, evaluation_models(Path(root))).items()}
    refine = starting_refine(LoadedCheckpoint.read("lmo").meta["inference"], "rgb")
    return objects, refine, refine_templates(models, refine)


def _errors(obj: StageObject, R, t, gt) -> torch.Tensor:
    n = len(R)
    return mssd(R, t, torch.as_tensor(gt.R).double().expand(n, 3, 3), torch.as_tensor(gt.t).double().expand(n, 3),
                obj.points, obj.symmetries) / obj.diameter


def _chosen_errors(gts, R, t) -> list[float]:
    """MSSD / diameter of poses R (N, 3, 3), t (N, 3) against their (object, ground truth) pairs ``gts``."""
    return [float(_errors(obj, R[k:k + 1], t[k:k + 1], gt)[0]) for k, (obj, gt) in enumerate(gts)]


def failures(pools_dir, root):
    objects, _, _ = _setup(root)
    rows = []
    for frame, _, refined in _frames_and_pools(pools_dir, root):
        for d, gt in _matched_gt(frame, refined).items():
            obj = objects[int(refined.obj_ids[d])]
            R, t = refined.pool_R[d].double(), refined.pool_t[d].double()
            error = _errors(obj, R, t, gt)
            at_true_depth = _errors(obj, R, t * (float(gt.t[2]) / t[:, 2:]), gt)
            c, b = int(refined.best[d]), int(error.argmin())
            rows.append((float(error[c]), float(error[b]), float(at_true_depth[c]), float(at_true_depth.min()),
                         abs(np.log(float(t[c, 2] / gt.t[2]))), abs(np.log(float(t[b, 2] / gt.t[2])))))
    a = np.array(rows)
    lost = (a[:, 0] > 0.2) & (a[:, 1] < 0.2)
    print(f"{len(a)} matched detections: chosen {_ar(a[:, 0]):.3f}, refined best {_ar(a[:, 1]):.3f}; at the true "
          f"depth {_ar(a[:, 2]):.3f}, {_ar(a[:, 3]):.3f}; chosen off by > 0.2 d while the pool holds one within: "
          f"{int(lost.sum())} ({int((lost & (a[:, 2] < 0.2)).sum())} right at the true depth); median |log z / z_gt| "
          f"chosen {np.median(a[:, 4]):.3f}, refined best {np.median(a[:, 5]):.3f}")


def sweep(pools_dir, root, targets):
    objects, refine, templates = _setup(root)
    results = {"stored": [], **{name: [] for name in SWEEP}}
    for frame, _, refined in _frames_and_pools(pools_dir, root):
        matched = _matched_gt(frame, refined)
        if not matched:
            continue
        image, K = frame.read_rgb(), torch.as_tensor(frame.K, dtype=torch.float64)
        ds = list(matched)
        ids = [int(refined.obj_ids[d]) for d in ds]
        R = torch.stack([refined.pool_R[d][int(refined.best[d])] for d in ds]).double()
        t = torch.stack([refined.pool_t[d][int(refined.best[d])] for d in ds]).double()

        gts = [(objects[i], matched[d]) for d, i in zip(ds, ids)]
        results["stored"] += _chosen_errors(gts, R, t)
        for name, polish in SWEEP.items():
            config = RefineConfig(rgb=refine.rgb, scores=refine.scores, polish=polish)
            results[name] += _chosen_errors(gts, *polished(image, K, R, t, ids, templates, config))
    matched_count = len(results["stored"])
    print(f"| chosen pose, polish | approx. AR_MSSD ({targets} targets) |\n|---|---|")
    for name, errors in results.items():
        print(f"| {name} | {_ar(errors) * matched_count / int(targets):.3f} |")


if __name__ == "__main__":
    command, *args = sys.argv[1:]
    {"failures": failures, "sweep": sweep}[command](*args)
