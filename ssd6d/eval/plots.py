"""PNG plots of the evaluation: F1 vs detection threshold, precision-recall, ADD recall vs threshold, error
histograms. Figures are drawn with matplotlib's Agg canvas directly (no pyplot state, works headless) and
written atomically (temporary file, then rename). Each function returns the written path.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ssd6d.io import write_atomic


def _figure() -> tuple[Figure, object]:
    fig = Figure(figsize=(5.0, 3.8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: plots are written as PNG (expected a .png path)")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    write_atomic(path, buffer.getvalue())
    return path


def _curves(curves: Mapping[str, Sequence], what: str) -> dict[str, np.ndarray]:
    if not curves:
        raise ValueError(f"nothing to plot: no {what} given")
    return {str(k): np.asarray(v, dtype=np.float64) for k, v in curves.items()}


def plot_f1_vs_threshold(thresholds, f1, path, precision=None, recall=None, title: str = "") -> Path:
    """F1 (and optionally precision, recall) of the detections against the score threshold."""
    fig, ax = _figure()
    ax.plot(thresholds, f1, label="F1", lw=2)
    if precision is not None:
        ax.plot(thresholds, precision, label="precision", ls="--")
    if recall is not None:
        ax.plot(thresholds, recall, label="recall", ls=":")
    best = int(np.nanargmax(f1))
    ax.scatter([thresholds[best]], [f1[best]], color="k", zorder=3, label=f"best F1 {f1[best]:.3f} @ {thresholds[best]:.2f}")
    ax.set(xlabel="detection score threshold", ylabel="value", ylim=(0, 1.02), title=title or "F1 vs threshold")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    return _save(fig, path)


def plot_precision_recall(curves: Mapping[str, tuple], path, title: str = "") -> Path:
    """Precision-recall curves, ``{label: (precision, recall)}``; labels may carry the AP."""
    if not curves:
        raise ValueError("nothing to plot: no precision-recall curves given")
    fig, ax = _figure()
    for label, (precision, recall) in curves.items():
        ax.step(recall, precision, where="post", label=str(label))
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.02), title=title or "precision-recall")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    return _save(fig, path)


def plot_add_recall(fractions, recalls: Mapping[str, Sequence], path, title: str = "") -> Path:
    """ADD (or ADD-S) recall against the acceptance threshold, as a fraction of the object diameter."""
    recalls = _curves(recalls, "recall curves")
    fig, ax = _figure()
    for label, recall in recalls.items():
        ax.plot(fractions, recall, label=label)
    ax.axvline(0.1, color="k", lw=0.8, ls="--", label="0.1 x diameter")
    ax.set(xlabel="threshold (fraction of diameter)", ylabel="recall", ylim=(0, 1.02), title=title or "ADD recall")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def plot_error_histogram(errors: Mapping[str, Sequence], path, xlabel: str, bins: int = 30,
                         thresholds: Sequence[float] = (), title: str = "") -> Path:
    """Stacked histograms of per-pose errors (one colour per label); optional vertical threshold lines."""
    errors = {k: v[np.isfinite(v)] for k, v in _curves(errors, "errors").items()}
    finite = np.concatenate(list(errors.values()))
    if finite.size == 0:
        raise ValueError("nothing to plot: all errors are NaN/inf")
    edges = np.histogram_bin_edges(finite, bins=bins)
    fig, ax = _figure()
    # Stacked: with several labels the bar tops still show the distribution of all errors together.
    ax.hist(list(errors.values()), bins=edges, stacked=True, label=[f"{k} (n={v.size})" for k, v in errors.items()])
    for th in thresholds:
        ax.axvline(th, color="k", lw=0.6, ls=":")
    ax.set(xlabel=xlabel, ylabel="count", title=title or "error histogram")
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_stage_recall(curves: Mapping[str, Mapping[str, Sequence]], thresholds: Mapping[str, Sequence], path,
                      title: str = "") -> Path:
    """Recall against threshold, one panel per metric (``{metric: {stage: recall}}``, ``{metric: thresholds}``;
    MSSD thresholds as fractions of the diameter, MSPD in px) and one curve per stage."""
    if not curves:
        raise ValueError("nothing to plot: no stage curves given")
    fig = Figure(figsize=(4.2 * len(curves), 3.8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(curves), squeeze=False)[0]
    labels = {"mssd": "MSSD threshold (fraction of diameter)", "mspd": "MSPD threshold (px at 640 width)"}
    for ax, (metric, stages) in zip(axes, curves.items()):
        for stage, recall in _curves(stages, "recall curves").items():
            ax.plot(thresholds[metric], recall, marker="o", ms=3, label=f"{stage} ({np.mean(recall):.3f})")
        ax.set(xlabel=labels.get(metric, metric), ylabel="recall", ylim=(0, 1.02))
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, title="stage (approx. AR)", title_fontsize=7)
    fig.suptitle(title or "pose recall by stage", fontsize=10)
    return _save(fig, path)
