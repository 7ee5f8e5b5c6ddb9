"""Evaluation speed: time to score 1,000 pose estimates with ADD, ADD-S, MSSD, MSPD, VSD (640 x 480).

    .venv/bin/python benchmarks/bench_eval.py [--estimates 1000] [--threads N] [--lmo-dir $SSD6D_LMO_DIR]

Model points: the LM-O driller's eval mesh (10,215 vertices) and the ape's (2,825) with LM-O data (--lmo-dir,
by default $SSD6D_LMO_DIR), else random points of the same counts. Poses: GT near 1 m, estimates with a few
cm / degrees of noise. VSD runs on synthetic 640 x 480 depth maps (planes with a bump) in blocks of 16 pairs. Prints a table.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch
from lmo_data import add_lmo_dir_argument, checked_lmo_dir
from scipy.spatial.transform import Rotation

from ssd6d.eval.bop import match_greedy
from ssd6d.eval.bop_errors import mspd, mssd, symmetry_transformations, vsd
from ssd6d.eval.pose import add, adds

K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def model_points(n_points: int, obj_id: int, lmo_dir: Path | None) -> tuple[np.ndarray, str]:
    if lmo_dir is not None:
        import trimesh

        mesh = trimesh.load(lmo_dir / "models_eval" / f"obj_{obj_id:06d}.ply", process=False)
        return np.asarray(mesh.vertices) / 1000.0, f"LM-O obj {obj_id} ({len(mesh.vertices)} pts)"
    rng = np.random.default_rng(obj_id)
    return rng.normal(size=(n_points, 3)) * 0.05, f"random ({n_points} pts)"


def poses(n: int, rng) -> tuple[np.ndarray, ...]:
    R_gt = Rotation.random(n, random_state=1).as_matrix()
    t_gt = np.array([0.0, 0.0, 1.0]) + rng.normal(size=(n, 3)) * 0.1
    R_est = (Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.05) * Rotation.from_matrix(R_gt)).as_matrix()
    t_est = t_gt + rng.normal(size=(n, 3)) * 0.02
    return R_est, t_est, R_gt, t_gt


def timed(fn, repeats: int = 1) -> float:
    fn()  # warm-up (allocations, lazy imports)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def vsd_time(n: int, block: int = 16) -> float:
    height, width = 480, 640  # the rendered object covers ~65k pixels (a large, close object)
    v, u = np.mgrid[0:height, 0:width]
    bump = 0.05 * np.exp(-((u - 320) ** 2 + (v - 240) ** 2) / (2 * 80.0**2))
    scene = np.full((height, width), 1.2) - bump
    gt = np.where(bump > 0.01, 1.0 - bump, 0.0)
    est = np.roll(gt, 7, axis=1) + 0.004
    d_est = torch.from_numpy(np.repeat(est[None], block, 0))
    d_gt = torch.from_numpy(np.repeat(gt[None], block, 0))

    def run():
        for _ in range(0, n, block):
            vsd(d_est, d_gt, scene, K, diameter=0.2)

    return timed(run)


def point_metric_rows(points, label, pose_batch, no_sym, one_sym) -> list[tuple[str, float]]:
    R_e, t_e, R_g, t_g = pose_batch
    return [
        (f"ADD, {label}", timed(lambda: add(R_e, t_e, R_g, t_g, points))),
        (f"ADD-S (KD-tree), {label}", timed(lambda: adds(R_e, t_e, R_g, t_g, points))),
        (f"MSSD no symmetry, {label}", timed(lambda: mssd(R_e, t_e, R_g, t_g, points, no_sym))),
        (f"MSSD 1 discrete symmetry, {label}", timed(lambda: mssd(R_e, t_e, R_g, t_g, points, one_sym))),
        (f"MSPD 1 discrete symmetry, {label}", timed(lambda: mspd(R_e, t_e, R_g, t_g, K, points, one_sym))),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimates", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    add_lmo_dir_argument(parser, ("models_eval",), optional="random model points")
    args = parser.parse_args()
    lmo_dir = checked_lmo_dir(parser, args.lmo_dir, ("models_eval",), optional=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    n = args.estimates
    rng = np.random.default_rng(0)
    R_e, t_e, R_g, t_g = poses(n, rng)
    no_sym = symmetry_transformations()
    one_sym = symmetry_transformations(np.diag([-1.0, -1.0, 1.0, 1.0])[None])
    cont_sym = symmetry_transformations(None, [{"axis": [0, 0, 1], "offset": [0, 0, 0]}])  # 315 rotations

    rows = []
    for obj_id, n_points in ((1, 2825), (8, 10215)):
        rows += point_metric_rows(*model_points(n_points, obj_id, lmo_dir), (R_e, t_e, R_g, t_g), no_sym, one_sym)
    points, label = model_points(2825, 1, lmo_dir)
    rows.append((f"MSSD continuous (315 rotations), {label}",
                 timed(lambda: mssd(R_e, t_e, R_g, t_g, points, cont_sym))))
    errors = rng.random((n, 1))
    rows.append(("BOP matching, 1 GT each, 10 thresholds",
                 timed(lambda: [match_greedy([1.0], e[None], [True], np.arange(0.05, 0.51, 0.05)) for e in errors])))
    rows.append(("VSD 640x480, 10 taus (synthetic depth)", vsd_time(n)))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {n} estimates, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{os.cpu_count()} CPUs, load average {load:.1f}")
    print(f"| {'metric':<58} | total s | ms / estimate |")
    print(f"|{'-' * 60}|---------|---------------|")
    for name, seconds in rows:
        print(f"| {name:<58} | {seconds:7.3f} | {1000 * seconds / n:13.3f} |")


if __name__ == "__main__":
    main()
