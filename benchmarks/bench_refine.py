"""Refinement and verification of the hypothesis pools of one LM-O frame, against the network forward.

    PYOPENGL_PLATFORM=egl .venv/bin/python benchmarks/bench_refine.py [--lmo-dir $SSD6D_LMO_DIR] [--repeats 3]

The frame, the 8 detections and their pools (conf/infer's size, 12 x 3) are ``bench_e2e.py``'s (oracle
outputs of the ground truth through the real decoder and pool, LM-O scene 2 image 3, 640 x 480); depth is
the ground-truth render (the LM-O slice has none). One torch thread. Every figure is printed with its ratio
to the network forward (mobilenetv3_small_100 at 160 with LM-O heads: backbone + heads) measured in the same
run.
Rows: the view templates of the 8 objects (built into an empty cache, then read back), and per mode the
refinement alone, the verification alone, and ``refine_and_select`` (refinement, verification of the refined
and the input poses, selection: what ``python -m ssd6d.detect refine=...`` runs per image; for RGB also
without the depth search).
Time: the best of the repeats after a warm-up; memory: the process's peak resident set and its rise.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import torch
from bench_e2e import LMO_NEEDS, MB, measure, network_stages
from lmo_data import add_lmo_dir_argument, checked_lmo_dir

from ssd6d.data.bop import load_frames, load_models
from ssd6d.data.network_input import resize_to_network_input
from ssd6d.geometry.views import inplane_angles, view_sphere
from ssd6d.refine import (
    RefineConfig,
    Templates,
    refine_and_select,
    refine_rgb,
    refine_rgbd,
    verify_rgb,
    verify_rgbd,
)
from ssd6d.render.renderer import Renderer

BACKBONE, SIZE = "mobilenetv3_small_100", 160


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_dir_argument(parser, LMO_NEEDS)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    lmo_dir = checked_lmo_dir(parser, args.lmo_dir, LMO_NEEDS)
    torch.set_num_threads(1)
    cpu = torch.device("cpu")
    models = load_models(lmo_dir, "models_eval")
    obj_ids = sorted(models)
    frame = load_frames(lmo_dir)[0]
    image, K = frame.read_rgb(), torch.from_numpy(frame.K)
    views, inplanes = view_sphere(3), inplane_angles()
    with tempfile.TemporaryDirectory() as cache:
        _, _, _, _, model, (pools, kept) = network_stages(BACKBONE, SIZE, cpu, frame, image, K, obj_ids, models,
                                                          views, inplanes, cache, args.repeats)
        x = resize_to_network_input(image[None], SIZE)
        with torch.no_grad():
            forward, _, _ = measure(lambda: model.heads(model.backbone(x)), 10, cpu)
        start = time.perf_counter()
        templates = Templates.build({i: m.mesh for i, m in models.items()}, RefineConfig().templates, cache)
        built = time.perf_counter() - start
        loaded, _, _ = measure(lambda: Templates.build({i: m.mesh for i, m in models.items()},
                                                       RefineConfig().templates, cache), 1, cpu)
    with Renderer({i: m.mesh for i, m in models.items()}, image.shape[2], image.shape[1]) as renderer:
        gts = frame.instances
        depth = torch.from_numpy(renderer.render([g.obj_id for g in gts], np.stack([g.R for g in gts]),
                                                 np.stack([g.t for g in gts]), frame.K, rgb=False).depth)

    pool_R, pool_t = pools.R.double(), pools.t.double()
    n, p = pool_R.shape[:2]
    detection_ids = [obj_ids[c] for c in kept.labels.tolist()]
    ids = [i for i in detection_ids for _ in range(p)]
    R, t = pool_R.reshape(n * p, 3, 3), pool_t.reshape(n * p, 3)

    def line(stage: str, seconds: float, memory=None, note: str = "") -> str:
        mem = f"{memory.peak / MB:.0f} | {(memory.peak - memory.start) / MB:+.0f}" if memory else " | "
        return f"| {stage} | {seconds * 1e3:.1f} | {seconds / forward:.0f}x | {mem} | {note} |"

    print(f"{n} detections x {p} hypotheses = {n * p}; torch threads {torch.get_num_threads()}\n")
    print("| stage | ms | x forward | peak MB | rise MB | notes |\n|---|---|---|---|---|---|")
    print(line(f"network forward ({BACKBONE} at {SIZE} + heads)", forward))
    print(line(f"templates of {len(models)} objects, built", built, note="once per mesh and settings, cached"))
    print(line("templates, read from the cache", loaded))
    for mode, refine, verify, data in (("rgb", refine_rgb, verify_rgb, image),
                                       ("rgbd", refine_rgbd, verify_rgbd, depth)):
        t_ref, m_ref, refined = measure(lambda refine=refine, data=data: refine(data, K, R, t, ids, templates),
                                        args.repeats, cpu)
        t_ver, m_ver, _ = measure(lambda verify=verify, data=data, refined=refined: verify(
            data, K, refined.R, refined.t, ids, templates), args.repeats, cpu)
        config, scene_depth = RefineConfig(mode=mode), depth if mode == "rgbd" else None
        t_all, m_all, _ = measure(lambda config=config, scene_depth=scene_depth: refine_and_select(
            image, K, pool_R, pool_t, detection_ids, templates, config, depth=scene_depth), args.repeats, cpu)
        ok = int((refined.status == 0).sum())
        print(line(f"refinement {mode}", t_ref, m_ref, f"{ok} of {n * p} converged"))
        print(line(f"verification {mode}", t_ver, m_ver))
        print(line(f"refine_and_select {mode}", t_all, m_all, "refinement + 2 verifications + selection"
                   + (f" + the depth search (±{config.depth_search:.0%})" if mode == "rgb" else "")))
        if mode == "rgb":  # the same without the depth search, for its cost
            plain = RefineConfig(mode=mode, depth_search=0.0)
            t_plain, m_plain, _ = measure(lambda plain=plain: refine_and_select(
                image, K, pool_R, pool_t, detection_ids, templates, plain), args.repeats, cpu)
            print(line("refine_and_select rgb, depth_search=0", t_plain, m_plain))


if __name__ == "__main__":
    main()
