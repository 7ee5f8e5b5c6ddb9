"""A probe that separates the backbone's features from the SSD head's placement (issue 27, step 1).

    python experiments/view_probe.py mode=crop minutes=10 +exp=demo
    python experiments/view_probe.py mode=roi minutes=10 +exp=demo

The same frozen backbone, view bank, composed scenes and labels as ``python -m ssd6d.train`` with the same
overrides; only the view decision moves. The box pose head (``ssd6d.model.box_pose.BoxPoseHead``: two 3x3
convolutions and two linear layers on 6 x 6 RoIAlign samples of the backbone's stride 8, 16 and 32 maps) trains
alone on each instance's ground-truth box, jittered as a detector's box would be:

- ``mode=crop``: each instance is cut out of the composed image (a square around its box, 1.15x its longer
  side) and resized to ``crop_size``; the backbone sees the object filling its input;
- ``mode=roi``: the backbone sees the whole image, as the SSD heads do; RoIAlign takes the box's cells.

``steps=N`` stops after N steps (sooner when ``minutes`` run out). ``min_visib=0.5`` trains on the instances at least half visible only. Validation: the instances of the run's
held-out full-render validation scenes (``val_images``) at their exact boxes, all and those at least half visible. Prints and writes (``out=``, default ``runs/probe/<mode>``) view and in-plane accuracy against minutes.

    python experiments/view_probe.py mode=ssd checkpoint=runs/demo/<time>/checkpoints/last.pt +exp=demo

scores a trained network's SSD heads on the same instances the same way: per instance, the view and in-plane
of the default box (IoU > 0.5 with its box) that scores the instance's class highest, the box that detection
would keep.
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch.nn import functional as F

import ssd6d.assets  # noqa: F401  (registers ${ssd6d_demo_root:})
from ssd6d.configs import CONF_DIR
from ssd6d.model.box_pose import NUM_MAPS, TRAINING_JITTER, flat_boxes, jitter_boxes


def build_probe(cfg, labeler, mode: str, crop_size: int):
    """The run's network with a box pose head (``ssd6d.model.box_pose``) of ``mode``; only that head trains."""
    model = instantiate(cfg.model, num_classes=labeler.num_classes, num_views=labeler.num_views,
                        num_inplanes=labeler.num_inplanes, box_pose=mode, box_pose_crop=crop_size, _convert_="all")
    model.requires_grad_(False).eval()
    model.box_pose.requires_grad_(True).train()
    return model


def box_logits(model, images: torch.Tensor, boxes: list[torch.Tensor], classes: torch.Tensor):
    """The box head's (view, in-plane) logits of per-image boxes of 0-based ``classes``; the backbone runs
    without gradients."""
    image_idx, flat = flat_boxes(boxes)
    with torch.no_grad():
        maps = {"pose_maps": model.backbone_maps(images, NUM_MAPS)} if model.box_pose.source == "roi" else {}
    return model.box_pose_logits(images, maps, image_idx, flat, classes)[:2]


def instances(ground_truth: list[dict], min_visib: float = 0.0) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
    """Boxes (per image), 0-based classes, views and in-plane bins of the instances at least ``min_visib``
    visible."""
    keep = [g["visib_fract"] >= min_visib for g in ground_truth]
    return ([g["boxes"].float()[k] for g, k in zip(ground_truth, keep)],
            torch.cat([g["labels"][k] - 1 for g, k in zip(ground_truth, keep)]),
            torch.cat([g["views"][k] for g, k in zip(ground_truth, keep)]),
            torch.cat([g["inplanes"][k] for g, k in zip(ground_truth, keep)]))


@torch.no_grad()
def evaluate(model, batches: list) -> dict:
    """View and in-plane accuracy on all instances, and on those at least half visible (``*_visible``)."""
    model.box_pose.eval()
    hits = dict.fromkeys(("view", "inplane", "view_visible", "inplane_visible", "count", "count_visible"), 0)
    for images, ground_truth in batches:
        boxes, classes, views, inplanes = instances(ground_truth)
        if not len(views):
            continue
        visible = torch.cat([g["visib_fract"] for g in ground_truth]) >= 0.5
        view_logits, inplane_logits = box_logits(model, images, boxes, classes)
        for suffix, rows in (("", slice(None)), ("_visible", visible)):
            hits["view" + suffix] += int((view_logits.argmax(1) == views)[rows].sum())
            hits["inplane" + suffix] += int((inplane_logits.argmax(1) == inplanes)[rows].sum())
            hits["count" + suffix] += int(views[rows].numel())
    model.box_pose.train()
    return {"view_accuracy": hits["view"] / hits["count"], "inplane_accuracy": hits["inplane"] / hits["count"],
            "view_accuracy_visible": hits["view_visible"] / max(hits["count_visible"], 1),
            "inplane_accuracy_visible": hits["inplane_visible"] / max(hits["count_visible"], 1),
            "instances": hits["count"], "instances_visible": hits["count_visible"]}


@torch.no_grad()
def evaluate_ssd_heads(model, batches: list) -> dict:
    """The SSD heads' view and in-plane accuracy per instance, at the default box (IoU > 0.5 with the instance's
    box) that scores its class highest; an instance without such a box counts as wrong."""
    from torchvision.ops import box_iou
    priors = model.priors(batches[0][0].shape[-1])
    hits_v = hits_r = count = 0
    for images, ground_truth in batches:
        outputs = model(images)
        scores = outputs["cls_logits"].softmax(-1)
        for b, g in enumerate(ground_truth):  # per image: all its instances at once
            if not len(g["labels"]):
                continue
            overlapping = box_iou(g["boxes"].float(), priors) > 0.5  # (M, A)
            class_scores = scores[b][:, g["labels"]].T.masked_fill(~overlapping, -1.0)  # (M, A)
            best = class_scores.argmax(dim=1)
            found = overlapping.any(dim=1)
            hits_v += int(((outputs["view_logits"][b, best].argmax(-1) == g["views"]) & found).sum())
            hits_r += int(((outputs["inplane_logits"][b, best].argmax(-1) == g["inplanes"]) & found).sum())
            count += len(g["labels"])
    return {"view_accuracy": hits_v / count, "inplane_accuracy": hits_r / count, "instances": count}


def main(argv: list[str]) -> None:
    options = dict(mode="crop", minutes=10.0, crop_size=96, batch_size=16, lr=1e-3, eval_every_minutes=2.0,
                   out=None, checkpoint=None, min_visib=0.0, steps=0)
    overrides = []
    for arg in argv:
        key = arg.split("=", 1)[0]
        if key in options:
            options[key] = type(options[key])(arg.split("=", 1)[1]) if options[key] is not None else arg.split("=", 1)[1]
        else:
            overrides.append(arg)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    torch.set_num_threads(cfg.torch_threads or torch.get_num_threads())
    torch.manual_seed(cfg.seed)
    data = instantiate(cfg.data, _convert_="all")
    data.prepare()
    from ssd6d.data.dataset import collate_detection
    val = data.val_dataset()
    val_batches = [collate_detection([val[i] for i in range(s, min(s + 8, len(val)))]) for s in range(0, len(val), 8)]
    if options["mode"] == "ssd":
        from ssd6d.model.checkpoint import load_checkpoint
        print(json.dumps(evaluate_ssd_heads(load_checkpoint(options["checkpoint"])[0], val_batches)))
        return
    labeler = data.labeler
    model = build_probe(cfg, labeler, options["mode"], options["crop_size"])
    composer = data.composer()
    optimizer = torch.optim.Adam(model.box_pose.parameters(), lr=options["lr"])
    out = Path(options["out"] or f"runs/probe/{options['mode']}")
    out.mkdir(parents=True, exist_ok=True)
    history, jitter = [], torch.Generator().manual_seed(1)

    def batch(step):
        return composer.compose(torch.Generator().manual_seed(cfg.seed * 100003 + step), options["batch_size"])

    start, step, next_eval, train_hits, train_count = time.time(), 0, 0.0, 0, 0
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(batch, 0)
        while True:
            minutes = (time.time() - start) / 60
            done = minutes >= options["minutes"] or 0 < options["steps"] <= step
            if minutes >= next_eval or done:
                row = dict(evaluate(model, val_batches), minutes=round(minutes, 2), step=step,
                           train_view_accuracy=train_hits / max(train_count, 1))
                history.append(row)
                print(json.dumps(row), flush=True)
                train_hits = train_count = 0
                next_eval += options["eval_every_minutes"]
                if done:
                    break
            images, ground_truth = pending.result()
            step += 1
            pending = pool.submit(batch, step)
            boxes, classes, views, inplanes = instances(ground_truth, options["min_visib"])
            if not len(views):
                continue
            boxes = [jitter_boxes(b, jitter, TRAINING_JITTER) for b in boxes]
            view_logits, inplane_logits = box_logits(model, images, boxes, classes)
            loss = cfg.loss.beta * F.cross_entropy(view_logits, views) + cfg.loss.gamma * F.cross_entropy(
                inplane_logits, inplanes)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            train_hits += int((view_logits.argmax(1) == views).sum())
            train_count += len(views)
    (out / "history.json").write_text(json.dumps(dict(options=options, overrides=overrides, history=history),
                                                 indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
