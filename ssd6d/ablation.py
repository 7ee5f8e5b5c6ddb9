"""The hypothesis-pool ablation of the paper's figure 7 (the "V and R sweep", evaluation side).

For every pool size (V views x R in-plane angles per detection) and refinement mode ("none": the best-scored
hypothesis as the network ranks it; "rgb": contour refinement; "rgbd": projective ICP on depth; both followed
by verification, which keeps the best-verified hypothesis of each pool) the checkpoint's detector runs on
every image of a BOP split (its ``test_targets_bop19.json`` images when it has them), writes a BOP results
CSV, and ``ssd6d.eval.report.write_report`` scores it. The table holds the mean over objects of the
paper's metrics (VSS, ADD, ADD-S: over the detected instances; F1).

Without refinement only the top hypothesis counts, so V x R changes nothing there; with refinement a larger
pool gives verification more candidates to choose from. Splits without depth images skip "rgbd" (a note
says so). Everything goes to ``out_dir``: ``V{V}_R{R}_{mode}/results.csv`` and ``.../eval/`` per setting,
``ablation.csv`` and ``ablation.md`` for the table.

    python -m ssd6d.ablation checkpoint=runs/demo/<time>/checkpoints/best.pt \\
        dataset_root=runs/demo/<time>/test_data out_dir=runs/ablation/demo
    python -m ssd6d.ablation checkpoint=... dataset_root=/data/bop/lmo "pool_sizes=[[1,1],[3,3]]" \\
        "refine_modes=[none,rgb]" infer.score_threshold=0.3

The command line is ``key=value`` pairs (OmegaConf dotlist) over ``AblationSettings``, whose defaults are
``pool_ablation``'s too. Decoding and
refinement start from the checkpoint's stored settings, with each ``infer.*`` / ``refine.*`` key given over them
(``ssd6d.pipeline.starting_decoder``, ``starting_refine``: the rule of ``detect`` and the API); the pool
sizes and modes are the ablation's own. Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera.
"""

from __future__ import annotations

import csv
import io
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import MISSING, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ssd6d.data.bop import Frame, load_frames, load_targets, write_detections_json, write_results_csv
from ssd6d.eval.report import write_report
from ssd6d.eval.tables import write_text_atomic
from ssd6d.infer import DecoderConfig
from ssd6d.pipeline import LoadedCheckpoint, build_detector, detect_frames, starting_refine
from ssd6d.refine import REFINE_MODES, RefineConfig

POOL_SIZES = ((1, 1), (3, 3), (12, 3))  # the top-1 pose, the paper's pool, the default (conf/infer)
METRICS = ("VSS", "ADD", "ADD-S", "F1")
COLUMNS = ("views", "inplanes", "pool", "refine", *METRICS, "estimates", "seconds_per_image")


@dataclass
class AblationSettings:
    """The command line's settings: ``pool_ablation``'s arguments of the same names, with their defaults."""

    checkpoint: str = MISSING
    dataset_root: str = MISSING
    split: str = "test"
    pool_sizes: list[list[int]] = field(default_factory=lambda: [list(p) for p in POOL_SIZES])
    refine_modes: list[str] = field(default_factory=lambda: list(REFINE_MODES))
    infer: dict[str, Any] = field(default_factory=dict)  # conf/infer/ keys over the checkpoint's stored decoding
    refine: dict[str, Any] = field(default_factory=dict)  # conf/refine/ keys over its stored refinement
    out_dir: str | None = None  # None = runs/ablation/<time>
    models_subdir: str = "models"


def default_infer() -> dict:
    """conf/infer/'s defaults (thresholds, NMS, pool size, reference-table cache)."""
    return asdict(DecoderConfig())


def ablation_dir(out_dir: str | Path | None) -> Path:
    """``out_dir``, or for None a new folder runs/ablation/<time>."""
    return Path(out_dir or f"runs/ablation/{time.strftime('%Y-%m-%d_%H-%M-%S')}")


def split_frames(root: Path, split: str) -> list[Frame]:
    """The frames write_report scores: the BOP'19 targets' images when the dataset lists them."""
    if split == "test" and (root / "test_targets_bop19.json").is_file():
        return load_frames(root, split, load_targets(root))
    return load_frames(root, split)


def check_pool_sizes(pool_sizes) -> list[tuple[int, int]]:
    pools = [tuple(p) for p in pool_sizes]
    if not pools or not all(len(p) == 2 and all(isinstance(n, int) and n >= 1 for n in p) for p in pools):
        raise ValueError(
            f"pool_sizes must be (views, inplanes) pairs of positive integers, got {pool_sizes!r}"
        )
    return pools


def mean_over_objects(paper: Mapping[str, Mapping], metric: str) -> float | None:
    values = [row[metric] for row in paper.values() if row.get(metric) is not None]
    return float(np.mean(values)) if values else None


def pool_ablation(
    checkpoint,
    dataset_root,
    split: str = AblationSettings.split,
    pool_sizes: Sequence[tuple[int, int]] = POOL_SIZES,
    refine_modes: Sequence[str] = REFINE_MODES,
    infer: Mapping | None = None,
    out_dir=AblationSettings.out_dir,
    models_subdir: str = AblationSettings.models_subdir,
    eval_models_subdir: str | None = None,
    names: Mapping[int, str] | None = None,
    refine: RefineConfig | Mapping | None = None,
) -> dict:
    """Detect, refine and evaluate ``split`` of ``dataset_root`` for every pool size and refinement mode.

    Args:
        checkpoint: an ssd6d checkpoint (.pt). dataset_root: a BOP dataset with ``models_subdir`` meshes.
        pool_sizes: (V, R) pairs, the infer group's top_views, top_inplanes. refine_modes: of "none", "rgb", "rgbd".
        infer: conf/infer/ options over the checkpoint's stored decoding (None: the stored one, else the
            defaults); top_views / top_inplanes are replaced.
        out_dir: where the tables and each setting's results go (None: runs/ablation/<time>).
        eval_models_subdir, names: as write_report's models_subdir and names.
        refine: the refinement settings (a RefineConfig, or conf/refine/ options over the stored ones),
            run with each mode of ``refine_modes``.
    Returns:
        ``{"rows": [one dict per setting, keys COLUMNS], "notes": [str], "markdown": str}``; also written to
        ``out_dir/ablation.csv`` and ``ablation.md``.
    """
    root = Path(dataset_root)
    out_dir = ablation_dir(out_dir)
    pools = check_pool_sizes(pool_sizes)
    unknown = [m for m in refine_modes if m not in REFINE_MODES]
    if unknown or not refine_modes:
        raise ValueError(
            f"refine_modes must be a non-empty subset of {REFINE_MODES}, got {list(refine_modes)}"
        )
    frames = split_frames(root, split)
    if not frames:
        raise ValueError(f"{root / split}: no images to run the ablation on")
    modes, notes = list(refine_modes), []
    no_depth = [f for f in frames if f.depth_path is None]
    if "rgbd" in modes and no_depth:
        modes.remove("rgbd")
        notes.append(
            f"rgbd skipped: {len(no_depth)} of {len(frames)} images of {root / split} have no depth image"
        )

    rows, renderer = [], None
    checkpoint = LoadedCheckpoint.read(checkpoint)  # once, for every pool size
    try:
        for views, inplanes in pools:
            options = {**(infer or {}), "top_views": views, "top_inplanes": inplanes}
            detector, meta, models = build_detector(checkpoint, options, root, models_subdir)
            settings = starting_refine(meta["inference"], refine)
            for mode in modes:
                setting = out_dir / f"V{views}_R{inplanes}_{mode}"
                boxes = []  # the network's boxes: detection F1 from them, pose IoU from the rendered poses
                estimates, renderer, seconds = detect_frames(detector, models, frames, replace(settings, mode=mode),
                                                             renderer=renderer, boxes=boxes)
                write_results_csv(setting / "results.csv", estimates)
                write_detections_json(setting / "detections.json", boxes)
                report = write_report(
                    root, setting / "results.csv", setting / "eval", split, eval_models_subdir, names,
                    detections=setting / "detections.json",
                )
                rows.append(
                    {
                        "views": views,
                        "inplanes": inplanes,
                        "pool": views * inplanes,
                        "refine": mode,
                        **{m: mean_over_objects(report["paper"], m) for m in METRICS},
                        "estimates": len(estimates),
                        "seconds_per_image": seconds / len(frames),
                    }
                )
                print(
                    f"V={views} R={inplanes} refine={mode}: VSS {rows[-1]['VSS']}, ADD {rows[-1]['ADD']} "
                    f"({rows[-1]['seconds_per_image']:.2f} s/image)"
                )
    finally:
        if renderer is not None:
            renderer.close()
    markdown = ablation_markdown(rows, notes, len(frames))
    write_text_atomic(out_dir / "ablation.md", markdown)
    write_text_atomic(out_dir / "ablation.csv", ablation_csv(rows))
    return {"rows": rows, "notes": notes, "markdown": markdown}


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def ablation_markdown(rows: Sequence[Mapping], notes: Sequence[str], num_images: int) -> str:
    """Markdown table: V, R, V x R, refinement, mean VSS / ADD / ADD-S / F1 (%), estimates, s per image."""
    lines = [
        f"## Hypothesis pool ablation ({num_images} images; means over objects, %)\n",
        "| V | R | V x R | refine | VSS | ADD | ADD-S | F1 | estimates | s/image |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        metrics = " | ".join(_percent(r[m]) for m in METRICS)
        lines.append(
            f"| {r['views']} | {r['inplanes']} | {r['pool']} | {r['refine']} | {metrics} | "
            f"{r['estimates']} | {r['seconds_per_image']:.2f} |"
        )
    return "\n".join(lines) + "\n" + "".join(f"\n_{note}_\n" for note in notes)


def ablation_csv(rows: Sequence[Mapping]) -> str:
    """CSV with COLUMNS; metrics as fractions, empty = not computed (no detected instance)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in rows:
        writer.writerow(["" if r[c] is None else r[c] for c in COLUMNS])
    return buffer.getvalue()


def read_ablation_csv(path) -> list[dict]:
    """Rows of an ablation.csv with numbers parsed (None where empty)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ablation table (python -m ssd6d.ablation writes ablation.csv)")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != list(COLUMNS):
            raise ValueError(f"{path}: expected the columns {list(COLUMNS)}, got {reader.fieldnames}")
        return [
            {c: v if c == "refine" else (None if v == "" else float(v)) for c, v in row.items()}
            for row in reader
        ]


def main(argv: Sequence[str]) -> dict:
    usage = "usage: python -m ssd6d.ablation checkpoint=<.pt> dataset_root=<BOP dataset> [key=value ...]"
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(AblationSettings), OmegaConf.from_dotlist(list(argv)))
    except OmegaConfBaseException as err:  # an unknown key, a value of the wrong type
        raise SystemExit(f"{usage}; {err}") from err
    for key in ("checkpoint", "dataset_root"):
        if OmegaConf.is_missing(cfg, key):
            raise SystemExit(f"{usage}; {key} is missing")
    settings = OmegaConf.to_container(cfg, resolve=True)
    settings["out_dir"] = ablation_dir(settings["out_dir"])
    settings["pool_sizes"] = [tuple(p) for p in settings["pool_sizes"]]
    result = pool_ablation(**settings)
    print(result["markdown"])
    print(f"tables and per-setting results: {settings['out_dir'].resolve()}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
