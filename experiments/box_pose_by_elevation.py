"""The box pose head's views and in-plane angles by the view's elevation (issue 27: where the in-plane errors are).

    python experiments/box_pose_by_elevation.py runs/demo/<time>/checkpoints/best.pt [more checkpoints] \
        -- +exp=demo data.val_images=400

Scores each checkpoint's box pose head on the held-out full-render validation scenes of the run that the overrides
after ``--`` describe (400 scenes of the demo: 930 instances, so that 0.03 is more than the noise; its 48 cannot
tell 0.55 from 0.60), at each instance's exact box. Per band of the labelled view's height above the equator
(its z: 0 at the equator, 1 at the pole) it prints the view accuracy, the in-plane accuracy (over all views:
``marginal_inplane_logits``), the in-plane accuracy where the view is right (read at that view), and two scores
that do not depend on how a rotation is cut into (view, in-plane) labels: the share of instances whose top
hypothesis (top view, its top in-plane angle) is within 15 degrees of the labelled rotation, and the share whose
3 x 3 pool holds one.

And, with no network, the share of poses whose in-plane label equals the bin of their in-plane angle about their
own viewing direction (the label is the turn left after the view is snapped to the nearest label view: near the
pole, where "up" turns fast with the azimuth, that depends on the label view).
"""

from __future__ import annotations

import sys

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

import ssd6d.assets  # noqa: F401  (registers the config resolvers, e.g. the demo's model folder)
from ssd6d.configs import CONF_DIR
from ssd6d.data.dataset import collate_detection
from ssd6d.geometry.rotation import (
    geodesic_angle,
    nearest_view_inplane,
    rotation_from_view_inplane,
)
from ssd6d.model.box_pose import flat_boxes, inplane_given_views, marginal_inplane_logits
from ssd6d.model.checkpoint import load_checkpoint

BANDS = ((0.0, 0.4), (0.4, 0.7), (0.7, 1.01))  # the labelled view's z
NEAR_DEG = 15.0
POOL = 3  # top views x top in-plane angles


def label_agreement(views: torch.Tensor, inplanes: torch.Tensor, n: int = 20000, seed: int = 0) -> dict:
    """Per band: the share of random hemisphere poses (in-plane angle uniform over the bins' range about their own
    viewing direction) whose in-plane label is the bin of that angle."""
    g = torch.Generator().manual_seed(seed)
    d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=1)
    d[:, 2] = d[:, 2].abs()
    step = float(inplanes[1] - inplanes[0]) if len(inplanes) > 1 else 1.0
    a = inplanes[0] + (inplanes[-1] - inplanes[0]) * torch.rand(n, generator=g, dtype=torch.float64)
    label = nearest_view_inplane(rotation_from_view_inplane(d, a), views, inplanes)
    own_bin = ((a - inplanes[0]) / step).round().long()
    z = views[label.view_idx, 2]
    return {band: float((label.inplane_idx == own_bin)[label.in_range & (z >= band[0]) & (z < band[1])].float().mean())
            for band in BANDS}


def score(model, batches, views: torch.Tensor, inplanes: torch.Tensor) -> torch.Tensor:
    """(N, 6) per instance: view z, view right, in-plane right (marginal), in-plane right at the right view (NaN
    where the view is wrong), top hypothesis within NEAR_DEG, a pool hypothesis within NEAR_DEG."""
    rows = []
    with torch.no_grad():
        for images, gt in batches:
            image_idx, boxes = flat_boxes([g["boxes"].float() for g in gt])
            classes = torch.cat([g["labels"] - 1 for g in gt])
            pose = model.box_pose_logits(images, {}, image_idx, boxes, classes)
            v, r = torch.cat([g["views"] for g in gt]), torch.cat([g["inplanes"] for g in gt])
            top_views = pose.view_logits.topk(POOL, dim=1).indices  # (N, k)
            top_inplanes = inplane_given_views(pose.inplane_logits, top_views).topk(POOL, dim=-1).indices  # (N, k, k)
            labelled = rotation_from_view_inplane(views[v], inplanes[r])
            pool = rotation_from_view_inplane(views[top_views][:, :, None].expand(-1, -1, POOL, -1), inplanes[top_inplanes])
            error = torch.rad2deg(geodesic_angle(pool, labelled[:, None, None].expand_as(pool)))  # (N, k, k)
            view_right = top_views[:, 0] == v
            inplane_at_view = torch.where(view_right, (top_inplanes[:, 0, 0] == r).float(), torch.nan)
            marginal = marginal_inplane_logits(pose.view_logits, pose.inplane_logits).argmax(dim=1)
            rows.append(torch.stack([views[v, 2], view_right.float(), (marginal == r).float(), inplane_at_view,
                                     (error[:, 0, 0] < NEAR_DEG).float(), (error.flatten(1).amin(1) < NEAR_DEG).float()], 1))
    return torch.cat(rows)


def main(argv: list[str]) -> None:
    split = argv.index("--") if "--" in argv else len(argv)
    checkpoints, overrides = argv[:split], argv[split + 1:]
    if not checkpoints:
        raise SystemExit(__doc__)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    data = instantiate(cfg.data, _convert_="all")
    data.prepare()
    val = data.val_dataset()
    batches = [collate_detection([val[i] for i in range(s, min(s + 8, len(val)))]) for s in range(0, len(val), 8)]
    views, inplanes = data.labeler.views.float(), data.labeler.inplanes.float()
    agreement = label_agreement(data.labeler.views, data.labeler.inplanes)
    print("| checkpoint | view z | instances | view acc. | in-plane acc. | in-plane, view right | top within 15 deg "
          "| 3 x 3 pool within 15 deg | labels = own-ray bin (no network) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in checkpoints:
        model, _ = load_checkpoint(path)
        rows = score(model.eval(), batches, views, inplanes)
        for band in (*BANDS, None):
            m = torch.ones(len(rows), dtype=torch.bool) if band is None else (rows[:, 0] >= band[0]) & (rows[:, 0] < band[1])
            at_view = rows[m, 3][~rows[m, 3].isnan()]
            name = "all" if band is None else f"{band[0]:.1f}-{min(band[1], 1.0):.1f}"
            share = "" if band is None else f"{agreement[band]:.3f}"
            print(f"| {path} | {name} | {int(m.sum())} | {rows[m, 1].mean():.3f} | {rows[m, 2].mean():.3f} | "
                  f"{at_view.mean():.3f} | {rows[m, 4].mean():.3f} | {rows[m, 5].mean():.3f} | {share} |")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(sys.argv[1:])
