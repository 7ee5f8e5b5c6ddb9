"""Writes the ablation notebooks of this folder (without outputs): ``python notebooks/make_notebooks.py``.

The notebooks are generated so that their code stays reviewable here; edit this file, rerun it, commit both.
tests/test_notebooks.py executes them and checks that the committed files match this script.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

# The repository root whether the kernel starts in notebooks/ (Jupyter) or at the root (nbclient, scripts).
FIND_ROOT = """\
from pathlib import Path

ROOT = Path.cwd().parent if Path.cwd().name == "notebooks" else Path.cwd()


def newest(folder: Path) -> Path:
    \"\"\"The most recently modified sub-folder of ``folder`` (what "latest" stands for).\"\"\"
    runs = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: p.stat().st_mtime) if folder.is_dir() else []
    if not runs:
        raise FileNotFoundError(f"{folder} holds no runs yet")
    return runs[-1]


def resolve(path: str) -> Path:
    path = Path(path) if Path(path).is_absolute() else ROOT / path
    return newest(path.parent) if path.name == "latest" and not path.exists() else path"""

LOSS_WEIGHT_CELLS = [
    new_markdown_cell("""\
# Loss-weight ablation

SSD-6D's loss is `L_fit + alpha * L_class + beta * L_view + gamma * L_inplane` (the paper uses
alpha = 1.5, beta = 2.5, gamma = 1.5). This notebook reads a Hydra multirun over these weights, e.g.

```bash
python -m ssd6d.train -m +exp=demo loss.alpha=1.0,1.5 loss.beta=2.5,3.5 loss.gamma=1.0,1.5
```

collects every job with `ssd6d.sweeps.collect_sweep` (overrides, resolved weights, final and best
validation metrics from TensorBoard) and plots the validation metric against each weight.
`python -m ssd6d.sweeps <sweep dir>` writes the same table as `sweep.md` / `sweep.csv`."""),
    new_markdown_cell(
        "**Parameters.** `SWEEP_DIR`: the multirun folder (default: the newest under "
        "`runs/multirun/`, or `$SSD6D_SWEEP_DIR`); `METRIC`: any `val/` TensorBoard tag."
    ),
    new_code_cell(
        """\
import os

SWEEP_DIR = os.environ.get("SSD6D_SWEEP_DIR", "runs/multirun/latest")
METRIC = os.environ.get("SSD6D_METRIC", "val/mean_accuracy")""",
        metadata={"tags": ["parameters"]},
    ),
    new_code_cell(FIND_ROOT),
    new_code_cell("""\
from IPython.display import Markdown, display

from ssd6d.sweeps import collect_sweep, sweep_table

sweep = resolve(SWEEP_DIR)
rows = collect_sweep(sweep)
print(f"{len(rows)} jobs in {sweep}")
display(Markdown(sweep_table(rows, METRIC)))"""),
    new_markdown_cell("""\
Each panel: one weight on the x axis, every job as a dot (its best validation value; crosses: the value at
the last step), and the line through the mean of the best values per weight value (the weight's marginal
effect, averaged over the other weights of the sweep)."""),
    new_code_cell("""\
import math

import matplotlib.pyplot as plt

WEIGHTS = ["loss.alpha", "loss.beta", "loss.gamma"]


def value(row, key):
    v = row.get(key)
    return math.nan if v is None else v


fig, axes = plt.subplots(1, len(WEIGHTS), figsize=(4 * len(WEIGHTS), 3.5), sharey=True)
for ax, weight in zip(axes, WEIGHTS):
    x = [value(r, weight) for r in rows]
    ax.scatter(x, [value(r, f"{METRIC} (best)") for r in rows], label="best")
    ax.scatter(x, [value(r, METRIC) for r in rows], marker="x", label="last step")
    levels = sorted({v for v in x if not math.isnan(v)})
    means = [sum(value(r, f"{METRIC} (best)") for r in rows if value(r, weight) == v)
             / sum(value(r, weight) == v for r in rows) for v in levels]
    ax.plot(levels, means, color="grey", linewidth=1)
    ax.set_xlabel(weight)
    ax.grid(alpha=0.3)
axes[0].set_ylabel(METRIC)
axes[0].legend()
fig.suptitle(f"{METRIC} against the loss weights ({sweep.name}, {len(rows)} jobs)")
fig.tight_layout()
plt.show()"""),
]

POOL_CELLS = [
    new_markdown_cell("""\
# Hypothesis-pool ablation (paper, figure 7)

Each detection yields a pool of V x R pose hypotheses (its V most likely views times its R most likely
in-plane rotations). Without refinement only the top hypothesis counts; with refinement (RGB contours or
RGB-D ICP) and verification, a larger pool lets verification pick a better pose, at the cost of refining
more hypotheses. `ssd6d.ablation.pool_ablation` runs detection + refinement + verification for every pool
size and mode on a BOP split and evaluates it (`ssd6d.eval.report`); this notebook plots mean VSS and ADD
against V x R. From the command line:

```bash
python -m ssd6d.ablation checkpoint=runs/demo/<time>/checkpoints/best.pt dataset_root=runs/demo/<time>/test_data
```"""),
    new_markdown_cell("""\
**Parameters.** `ABLATION_DIR`: an ablation output folder (default: the newest under `runs/ablation/`, or
`$SSD6D_ABLATION_DIR`). When `$SSD6D_CHECKPOINT` and `$SSD6D_DATASET` are set the ablation is run first,
into `ABLATION_DIR`, with `$SSD6D_POOL_SIZES` (JSON), `$SSD6D_REFINE_MODES` (comma separated) and
`$SSD6D_INFER` (JSON overrides of conf/infer/default.yaml)."""),
    new_code_cell(
        """\
import json
import os

ABLATION_DIR = os.environ.get("SSD6D_ABLATION_DIR", "runs/ablation/latest")
CHECKPOINT = os.environ.get("SSD6D_CHECKPOINT")
DATASET = os.environ.get("SSD6D_DATASET")
POOL_SIZES = json.loads(os.environ.get("SSD6D_POOL_SIZES", "[[1, 1], [3, 3], [5, 5]]"))
REFINE_MODES = os.environ.get("SSD6D_REFINE_MODES", "none,rgb,rgbd").split(",")
INFER = json.loads(os.environ.get("SSD6D_INFER", "{}"))""",
        metadata={"tags": ["parameters"]},
    ),
    new_code_cell(FIND_ROOT),
    new_code_cell("""\
import time

from IPython.display import Markdown, display

from ssd6d.ablation import default_infer, pool_ablation, read_ablation_csv

if CHECKPOINT and DATASET:  # run it first; into a new folder named by the time when ABLATION_DIR is ".../latest"
    out = Path(ABLATION_DIR) if Path(ABLATION_DIR).name != "latest" else Path("runs/ablation") / time.strftime("%Y-%m-%d_%H-%M-%S")
    out = out if out.is_absolute() else ROOT / out
    pool_ablation(CHECKPOINT, DATASET, pool_sizes=[tuple(p) for p in POOL_SIZES], refine_modes=REFINE_MODES,
                  infer={**default_infer(), **INFER}, out_dir=out)
else:
    out = resolve(ABLATION_DIR)
rows = read_ablation_csv(out / "ablation.csv")
display(Markdown((out / "ablation.md").read_text()))"""),
    new_markdown_cell("""\
VSS (visual surface similarity of the rendered masks) and ADD (< 10 % of the diameter) are means over the
objects, each over its detected instances; one line per refinement mode. "none" is flat by construction."""),
    new_code_cell("""\
import math

import matplotlib.pyplot as plt


def value(row, key):
    return math.nan if row[key] is None else 100 * row[key]


# one x position per (V, R) setting, ordered by pool size V x R
settings = sorted({(int(r["views"]), int(r["inplanes"])) for r in rows}, key=lambda vr: (vr[0] * vr[1], vr))
position = {vr: i for i, vr in enumerate(settings)}


def where(row):
    return position[(int(row["views"]), int(row["inplanes"]))]


fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
for ax, metric in zip(axes, ("VSS", "ADD")):
    for mode in dict.fromkeys(r["refine"] for r in rows):
        mine = sorted((r for r in rows if r["refine"] == mode), key=where)
        ax.plot([where(r) for r in mine], [value(r, metric) for r in mine], marker="o", label=mode)
    ax.set_xticks(range(len(settings)), [f"{v}x{r}" for v, r in settings])
    ax.set_xlabel("pool size V x R")
    ax.set_ylabel(f"mean {metric} (%)")
    ax.grid(alpha=0.3)
axes[0].legend(title="refine")
fig.tight_layout()
plt.show()"""),
]


def notebooks() -> dict[str, nbformat.NotebookNode]:
    """File name -> notebook, without outputs, with the python3 kernel."""
    meta = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    made = {}
    for name, cells in (
        ("loss_weight_ablation.ipynb", LOSS_WEIGHT_CELLS),
        ("pool_ablation.ipynb", POOL_CELLS),
    ):
        nb = new_notebook(cells=cells, metadata=meta)
        for i, cell in enumerate(nb.cells):
            cell.id = f"{Path(name).stem}-{i}"  # stable ids: regenerating changes nothing
        made[name] = nb
    return made


def main() -> None:
    for name, nb in notebooks().items():
        nbformat.validate(nb)
        nbformat.write(nb, HERE / name)
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
