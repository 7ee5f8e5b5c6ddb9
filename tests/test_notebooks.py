"""notebooks/: both ablation notebooks execute (nbclient, a kernel on this interpreter) on tiny runs made here
and show their table and figure; the committed files carry no outputs and match notebooks/make_notebooks.py."""

import importlib.util
import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from test_ablation import INFER
from test_sweeps import tiny_multirun
from tiny_demo import tiny_demo_run

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
KERNEL = "ssd6d-test-python"


@pytest.fixture
def kernel_env(tmp_path, monkeypatch):
    """A kernelspec running this interpreter (the venv's), found first through JUPYTER_PATH; one torch thread."""
    spec = tmp_path / "jupyter" / "kernels" / KERNEL
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": KERNEL, "language": "python"})
    )
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    for key, value in {
        "OMP_NUM_THREADS": "1",
        "PYOPENGL_PLATFORM": "egl",
        "MPLBACKEND": "module://matplotlib_inline.backend_inline",
    }.items():
        monkeypatch.setenv(key, value)
    return monkeypatch


def execute(name: str, cwd: Path) -> nbformat.NotebookNode:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, kernel_name=KERNEL, timeout=300, resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def outputs(nb, kind: str) -> list[str]:
    """Every output's ``kind`` data (e.g. "text/markdown", "image/png") and printed text."""
    found = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if kind == "stream" and out.output_type == "stream":
                found.append(out.text)
            elif kind in out.get("data", {}):
                found.append(out.data[kind])
    return found


@pytest.mark.slow  # a kernel runs a training sweep; tests/test_sweeps.py checks the table it reads
def test_loss_weight_notebook_tables_and_plots_a_tiny_sweep(kernel_env, tmp_path, tmp_path_factory):
    sweep = tiny_multirun(tmp_path_factory.getbasetemp())
    kernel_env.setenv("SSD6D_SWEEP_DIR", str(sweep))
    nb = execute("loss_weight_ablation.ipynb", tmp_path)
    (table,) = outputs(nb, "text/markdown")
    lines = table.splitlines()
    assert lines[0].startswith("| job | loss.alpha | val/mean_accuracy |")
    assert [line.split(" | ")[:2] for line in lines[2:]] == [["| 0", "1.0"], ["| 1", "1.5"]]
    assert f"2 jobs in {sweep}" in "".join(outputs(nb, "stream"))
    assert len(outputs(nb, "image/png")) == 1


@pytest.mark.slow  # a kernel runs the ablation, which tests/test_ablation.py checks
def test_pool_notebook_runs_the_ablation_and_plots_it(kernel_env, tmp_path, tmp_path_factory):
    run = tiny_demo_run(tmp_path_factory.getbasetemp())
    out = tmp_path / "ablation"
    settings = {
        "SSD6D_CHECKPOINT": run / "checkpoints" / "best.pt",
        "SSD6D_DATASET": run / "test_data",
        "SSD6D_ABLATION_DIR": out,
        "SSD6D_POOL_SIZES": "[[1, 1], [2, 2]]",
        "SSD6D_REFINE_MODES": "none,rgb",
        "SSD6D_INFER": json.dumps(INFER),
    }
    for key, value in settings.items():
        kernel_env.setenv(key, str(value))
    nb = execute("pool_ablation.ipynb", tmp_path)
    (table,) = outputs(nb, "text/markdown")
    assert table == (out / "ablation.md").read_text()
    settings_shown = [
        line.split(" | ")[:4] for line in table.splitlines() if line.startswith("| ") and "---" not in line
    ]
    assert settings_shown[1:] == [
        ["| 1", "1", "1", "none"],
        ["| 1", "1", "1", "rgb"],
        ["| 2", "2", "4", "none"],
        ["| 2", "2", "4", "rgb"],
    ]
    assert len(outputs(nb, "image/png")) == 1

    # Reading an existing ablation folder (no checkpoint given) shows the same table.
    for key in ("SSD6D_CHECKPOINT", "SSD6D_DATASET"):
        kernel_env.delenv(key)
    assert outputs(execute("pool_ablation.ipynb", tmp_path), "text/markdown") == [table]


@pytest.mark.parametrize("name", ["loss_weight_ablation.ipynb", "pool_ablation.ipynb"])
def test_committed_notebooks_have_no_outputs_and_match_their_generator(name):
    spec = importlib.util.spec_from_file_location("make_notebooks", NOTEBOOKS / "make_notebooks.py")
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    text = (NOTEBOOKS / name).read_text()
    assert text == nbformat.writes(generator.notebooks()[name]) + "\n"
    nb = nbformat.reads(text, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)
    assert "parameters" in code[0].metadata.get("tags", [])
