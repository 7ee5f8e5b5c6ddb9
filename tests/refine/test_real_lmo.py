"""Real-data figure: perturbed ground-truth poses on the 20 real LM-O frames (RGB only), refined by
``refine_rgb`` alone and by ``refine_and_select`` (refinement kept only where verification agrees).
Prints ADD recall (ADD < 0.1 diameter) and mean rotation / translation errors before and after."""

import numpy as np
import pytest
import torch

from refine.refine_scenes import NEAR_TRUTH_PRIOR, perturb
from ssd6d.data.bop import load_frames, load_models
from ssd6d.eval.pose import add, rotation_error_deg, translation_error
from ssd6d.refine import RefineConfig, TemplateConfig, Templates, refine_and_select, refine_rgb
from ssd6d.refine.config import PolishConfig, RgbRefineConfig


def summary(name, R, t, frames_gt, models):
    Rg, tg, ids = frames_gt
    add_error = torch.cat(
        [add(R[i : i + 1], t[i : i + 1], Rg[i], tg[i], models[o].mesh.vertices) for i, o in enumerate(ids)]
    )
    diameters = torch.tensor([models[o].diameter for o in ids], dtype=torch.float64)
    recall = (add_error < 0.1 * diameters).double().mean().item()
    rot = rotation_error_deg(R, Rg).mean().item()
    trans = translation_error(t, tg).mean().item() * 1000
    print(
        f"{name:28s} ADD recall {recall:.3f}  mean rot {rot:6.2f} deg  mean trans {trans:6.1f} mm  "
        f"median ADD {add_error.median().item() * 1000:6.1f} mm"
    )
    return recall, add_error


# perturb()'s starts (1-3 cm off): its tight prior, not the defaults' free rotation and depth for box starts
GUARD_ONLY = RefineConfig(mode="rgb", depth_search=0.0, polish=PolishConfig(depth_search=0.0, n_rounds=0),
                          rgb=RgbRefineConfig(prior_sigma=NEAR_TRUTH_PRIOR))


@pytest.mark.slow
def test_real_lmo_refinement_figure(lmo_dir):
    models = load_models(lmo_dir, "models_eval")
    frames = load_frames(lmo_dir)
    rng = np.random.default_rng(0)
    inputs, raw, guarded = [], [], []
    templates = Templates.build({k: m.mesh for k, m in models.items()}, TemplateConfig())
    for frame in frames:
        image, ids = frame.read_rgb(), [g.obj_id for g in frame.instances]
        Rg = np.stack([g.R for g in frame.instances])
        tg = np.stack([g.t for g in frame.instances])
        R0, t0 = zip(*(perturb(rng, g.R, g.t, 1) for g in frame.instances))
        R0, t0 = np.concatenate(R0), np.concatenate(t0)
        result = refine_rgb(image, frame.K, R0, t0, ids, templates, GUARD_ONLY.rgb)
        # the guard alone: the verification-driven depth searches (on by default, chosen on synthetic scenes)
        # scatter the depth on these real frames from starts 1-3 cm off (2026-12-24: ADD recall 0.316 with both,
        # 0.310 without the +-15 % search, 0.222 without the polish, 0.481 without either; median |dz| 17-25 mm
        # against 8 mm), which this figure is not about (docs/lmo_cpu.md)
        selection = refine_and_select(
            image, frame.K, R0[:, None], t0[:, None], ids, templates, GUARD_ONLY
        )
        inputs.append((R0, t0, Rg, tg, ids))
        raw.append((result.R, result.t))
        guarded.append((selection.R, selection.t))
    Rg = torch.as_tensor(np.concatenate([x[2] for x in inputs]))
    tg = torch.as_tensor(np.concatenate([x[3] for x in inputs]))
    ids = [o for x in inputs for o in x[4]]
    gt = (Rg, tg, ids)
    print(
        f"\n{len(ids)} LM-O instances in {len(frames)} real frames, start 5-15 deg / 1-3 cm off the ground truth"
    )
    before, _ = summary(
        "perturbed (input)",
        torch.as_tensor(np.concatenate([x[0] for x in inputs])),
        torch.as_tensor(np.concatenate([x[1] for x in inputs])),
        gt,
        models,
    )
    summary("refine_rgb", torch.cat([x[0] for x in raw]), torch.cat([x[1] for x in raw]), gt, models)
    after, add_after = summary(
        "refine_and_select (guarded)",
        torch.cat([x[0] for x in guarded]),
        torch.cat([x[1] for x in guarded]),
        gt,
        models,
    )
    assert torch.isfinite(add_after).all()
    assert after > before + 0.1 and after >= 0.45  # 0.253 -> 0.481 (seed 0; rendered contours: 0.468)
