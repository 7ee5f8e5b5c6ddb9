"""A render-and-compare depth correction: from a detection's image crop and the render of a pose in it, the
factor its depth is off by (``render_compare.py``'s network, one output read as log(z_true / z)).

    python experiments/train_depth_corrector.py collect runs/cmp/synth_train,runs/cmp/synth_train2 runs/cmp/depth_train.pt
    python experiments/train_depth_corrector.py fit runs/cmp/depth_train.pt runs/cmp/depth.pt
    python experiments/train_depth_corrector.py evaluate runs/cmp/clutter_stored runs/exp/synth_lmo_clutter runs/cmp/depth.pt 141

``collect`` poses every ground-truth instance (at least 30 % visible) of synthetic training scenes a few times: its
rotation turned by up to 10 deg, its depth scaled by 1 + U(-0.12, 0.12) along its ray, its crop cut about its
whole box with each corner moved by up to 10 % (a detector's box). ``evaluate`` corrects the chosen pose of each
detection of stored refined pools (``diagnose``'s pools.pt) and reports approx. AR_MSSD over the targets.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from render_compare import (
    PoseComparator,
    SurfacePoints,
    crop_intrinsics,
    crop_windows,
    image_crops,
    save_head,
    splat_renders,
)
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from ssd6d.data.bop.models import load_models
from ssd6d.data.bop.scenes import load_frames
from ssd6d.model.box_pose import jitter_boxes

torch.set_num_threads(2)
SIZE = 96


def _sample(model, surface, image, K, box, obj_id, R, t):
    window = crop_windows(box[None])
    K_crop = crop_intrinsics(K, window, SIZE)
    render = splat_renders(surface, [obj_id], R[None], t[None], K_crop, SIZE)
    return (model.features(image_crops(image, window, SIZE))[0].half(), model.features(render[:, :3])[0].half(),
            torch.nn.functional.adaptive_avg_pool2d(render[:, 3:], SIZE // 4)[0].half())


def collect(roots, out, per_instance: int = 4, seed: int = 0):
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    model = PoseComparator()
    samples = []
    for root in roots.split(","):
        models = load_models(root)
        surface = SurfacePoints.sample({i: m.mesh for i, m in models.items()}, count=32000)
        for frame in tqdm(load_frames(root, "test"), desc=f"collect {root}"):
            image, K = frame.read_rgb(), torch.as_tensor(frame.K, dtype=torch.float64)
            for gt in frame.instances:
                if gt.visib_fract < 0.3:
                    continue
                for _ in range(per_instance):
                    turn = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(10 / 1.6) / np.sqrt(3)).as_matrix()
                    R = torch.as_tensor(turn @ gt.R)
                    factor = 1 + rng.uniform(-0.12, 0.12)
                    t = torch.as_tensor(gt.t) * factor
                    box = jitter_boxes(torch.as_tensor(gt.bbox_obj, dtype=torch.float64)[None], generator)[0]
                    image_f, render_f, mask = _sample(model, surface, image, K, box, gt.obj_id, R, t)
                    samples.append({"image": image_f, "render": render_f, "mask": mask,
                                    "target": float(-np.log(factor)), "obj_id": gt.obj_id})
    torch.save(samples, out)
    print(f"{len(samples)} samples -> {out}")


def fit(samples_path, out, epochs: int = 15, lr: float = 2e-3, batch: int = 32, seed: int = 0):
    torch.manual_seed(seed)
    samples = torch.load(samples_path, weights_only=False)
    val = samples[: len(samples) // 10]  # the first scenes, held out of the fit
    train = samples[len(samples) // 10:]
    model = PoseComparator()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=1e-4)
    steps = epochs * (len(train) // batch)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, lr, total_steps=steps, pct_start=0.1)

    def stack(items):
        return (torch.stack([s["image"] for s in items]).float(), torch.stack([s["render"] for s in items]).float(),
                torch.stack([s["mask"] for s in items]).float(), torch.tensor([s["target"] for s in items]))

    for epoch in range(epochs):
        model.train()
        order = torch.randperm(len(train)).tolist()
        total = 0.0
        for k in range(len(train) // batch):
            fi, fr, m, y = stack([train[i] for i in order[k * batch:(k + 1) * batch]])
            loss = torch.nn.functional.smooth_l1_loss(model(fi, fr, m), y, beta=0.02)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total += float(loss)
        model.eval()
        with torch.no_grad():
            fi, fr, m, y = stack(val)
            error = (model(fi, fr, m) - y).abs()
        print(f"epoch {epoch}: train loss {total / (len(train) // batch):.4f}; held-out |log error| median "
              f"{float(error.median()):.4f} (uncorrected {float(y.abs().median()):.4f})")
    save_head(model, out)


def evaluate(pools_dir, dataset_root, weights, targets):
    sys.path.insert(0, str(Path(__file__).parent))
    import train_comparator as tc

    from ssd6d.eval.bop_errors import mssd
    from ssd6d.eval.report import evaluation_models
    from ssd6d.eval.stages import StageObject
    models = load_models(dataset_root)
    objects = {i: StageObject.of(m) for i, m in load_models(dataset_root, evaluation_models(Path(dataset_root))).items()}
    surface = SurfacePoints.sample({i: m.mesh for i, m in models.items()}, count=32000)
    model = PoseComparator()
    model.load_state_dict(torch.load(weights, weights_only=True), strict=False)
    model.eval()
    rows = {"chosen": [], "chosen, corrected once": [], "chosen, corrected twice": [], "chosen at the true depth": []}
    ratios = {k: [] for k in rows}
    with torch.no_grad():
        for frame, network, refined in tqdm(tc._frames_and_pools(pools_dir, dataset_root), desc="evaluate"):
            image, K = frame.read_rgb(), torch.as_tensor(frame.K, dtype=torch.float64)
            for d, gt in tc._matched_gt(frame, refined).items():
                obj_id, c = int(refined.obj_ids[d]), int(refined.best[d])
                o = objects[obj_id]
                R, t = refined.pool_R[d][c].double(), refined.pool_t[d][c].double()
                poses = {"chosen": t, "chosen at the true depth": t * float(gt.t[2]) / t[2]}
                for name in ("chosen, corrected once", "chosen, corrected twice"):
                    for _ in range(1 if "once" in name else 2):
                        fi, fr, m = (x.float()[None] for x in _sample(model, surface, image, K, refined.boxes[d].double(),
                                                                        obj_id, R, t))
                        t = t * torch.exp(model(fi, fr, m)[0].double())
                    poses[name] = t
                    t = refined.pool_t[d][c].double()
                for name, t_ in poses.items():
                    e = mssd(R[None], t_[None], torch.as_tensor(gt.R)[None].double(), torch.as_tensor(gt.t)[None].double(),
                             o.points, o.symmetries) / o.diameter
                    rows[name].append(float(e[0]))
                    ratios[name].append(abs(np.log(float(t_[2]) / float(gt.t[2]))))
    th = np.arange(0.05, 0.51, 0.05)
    for name, e in rows.items():
        e = np.asarray(e)
        print(f"| {name} | {float((e[:, None] < th).mean()) * len(e) / targets:.3f} | {np.median(ratios[name]):.4f} |")


if __name__ == "__main__":
    command, *args = sys.argv[1:]
    if command == "evaluate":
        evaluate(args[0], args[1], args[2], int(args[3]))
    else:
        {"collect": collect, "fit": fit}[command](*args)
