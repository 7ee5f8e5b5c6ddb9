"""Training and validation curves of runs, side by side, from their TensorBoard logs.

``python -m ssd6d.training.curves out.png runs/<a> [runs/<b> ...]`` draws, for each run, the training loss
(total and view terms, smoothed) against the validation loss on the held-out full renders, and the
validation view / in-plane accuracy (of the SSD heads, and of a box pose head where
the run has one) and F1: a validation loss that rises while the training loss falls
is the failure this picture is for.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

PANELS = (  # title, [(tag, style label)]
    ("total loss", [("loss/total", "train"), ("val/loss_total", "validation")]),
    ("view loss", [("loss/view", "train"), ("val/loss_view", "validation"),
                   ("loss/box_view", "train, box head"), ("val/loss_box_view", "validation, box head")]),
    ("in-plane loss", [("loss/inplane", "train"), ("val/loss_inplane", "validation"),
                       ("loss/box_inplane", "train, box head"), ("val/loss_box_inplane", "validation, box head")]),
    ("validation accuracy / F1", [("val/view_accuracy", "view"), ("val/inplane_accuracy", "in-plane"),
                                  ("val/box_view_accuracy", "view, box head"),
                                  ("val/box_inplane_accuracy", "in-plane, box head"), ("val/f1", "F1")]),
    ("box correction loss", [("loss/box_fit", "train, jittered boxes"), ("val/loss_box_fit", "validation, exact boxes"),
                             ("loss/box_fit_aux", "train, view trunk's (a task only)")]),
)


def read_scalars(run_dir: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{tag: (steps, values)} of a run's ``tensorboard/`` folder (every point kept)."""
    board = Path(run_dir) / "tensorboard"
    if not board.is_dir():
        raise FileNotFoundError(f"{board} does not exist (expected a training run directory)")
    events = EventAccumulator(str(board), size_guidance={"scalars": 0}).Reload()
    return {tag: (np.array([e.step for e in events.Scalars(tag)]), np.array([e.value for e in events.Scalars(tag)]))
            for tag in events.Tags()["scalars"]}


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) < window or window < 2:
        return values
    kernel = np.ones(window) / window
    return np.convolve(np.pad(values, (window // 2, window - 1 - window // 2), mode="edge"), kernel, "valid")


def plot_training_curves(runs: dict[str, str | Path], out: str | Path, smooth: int = 10) -> Path:
    """One row of ``PANELS`` per run ({label: run directory}); the PNG is written atomically to ``out``."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ssd6d.io import write_atomic

    fig, axes = plt.subplots(len(runs), len(PANELS), figsize=(4.2 * len(PANELS), 3.2 * len(runs)), squeeze=False)
    for row, (label, run_dir) in zip(axes, runs.items()):
        scalars = read_scalars(run_dir)
        for ax, (title, series) in zip(row, PANELS):
            for tag, name in series:
                if tag not in scalars:
                    continue
                steps, values = scalars[tag]
                validation = tag.startswith("val/")
                ax.plot(steps, values if validation else _smooth(values, smooth), marker="o" if validation else None,
                        markersize=3, label=name)
            ax.set_title(f"{label}: {title}", fontsize=9)
            ax.set_xlabel("step")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    write_atomic(Path(out), buffer.getvalue())
    return Path(out)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: python -m ssd6d.training.curves out.png RUN_DIR [RUN_DIR ...]")
    plot_training_curves({Path(d).name: d for d in sys.argv[2:]}, sys.argv[1])
