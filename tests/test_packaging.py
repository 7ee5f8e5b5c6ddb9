"""A plain ``pip install .`` runs every command: what ssd6d/ imports is a runtime dependency of pyproject.toml,
and the wheel carries the package's modules, its assets and conf/ (as ssd6d/conf/, found by ssd6d.configs)."""

import ast
import importlib.metadata
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ssd6d.configs import CONF_DIR

tomllib = pytest.importorskip("tomllib", reason="Python >= 3.11 reads pyproject.toml with tomllib")

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "ssd6d"
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def distribution_key(name: str) -> str:
    """PEP 503's normalized form: PyYAML, pyyaml and py_yaml are one distribution."""
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_names(requirements: list[str]) -> set[str]:
    return {distribution_key(re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", r.strip()).group()) for r in requirements}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def runtime_imports(source: str, filename: str = "<source>") -> dict[str, int]:
    """Top-level names of the absolute imports in ``source`` (module level, in functions, classes, try blocks;
    not under ``if TYPE_CHECKING:``), each with its first line number."""
    found: dict[str, int] = {}

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.setdefault(alias.name.split(".")[0], node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.setdefault(node.module.split(".")[0], node.lineno)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(source, filename))
    return found


def undeclared_imports(package: Path, runtime_requirements: list[str]) -> list[str]:
    """``file:line imports X (distribution D)`` for every third-party import under ``package`` that
    ``runtime_requirements`` do not name (the standard library and the package itself are fine)."""
    declared = requirement_names(runtime_requirements)
    distributions = importlib.metadata.packages_distributions()
    problems = []
    for path in sorted(package.rglob("*.py")):
        for name, line in runtime_imports(path.read_text(), str(path)).items():
            if name in sys.stdlib_module_names or name in ("__future__", package.name):
                continue
            provided_by = {distribution_key(d) for d in distributions.get(name, [])}
            if not provided_by & declared:
                where = f"{path.relative_to(package.parent)}:{line}"
                what = f"distribution {sorted(provided_by)}" if provided_by else "no installed distribution"
                problems.append(f"{where} imports {name} ({what}), not a runtime dependency in pyproject.toml")
    return problems


def test_the_import_scanner_sees_every_kind_of_import():
    source = """
import os, numpy.linalg
from scipy import spatial
from . import sibling
from typing import TYPE_CHECKING
if TYPE_CHECKING:
    from typing_extensions import Self
else:
    import tqdm
try:
    import cv2
except ImportError:
    pass

def render():
    from pyrender import Scene

class Model:
    def fit(self):
        import timm.layers
"""
    assert set(runtime_imports(source)) == {"os", "numpy", "scipy", "typing", "tqdm", "cv2", "pyrender", "timm"}


def test_ssd6d_imports_only_its_runtime_dependencies():
    problems = undeclared_imports(PACKAGE, PYPROJECT["project"]["dependencies"])
    assert problems == [], "\n".join(problems)


def test_a_dev_only_import_is_caught(tmp_path):
    """The check really fails: a copy of the package with one function-level ``import pytest`` added."""
    package = tmp_path / "ssd6d"
    shutil.copytree(PACKAGE, package, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    loss = package / "loss.py"
    loss.write_text(loss.read_text() + "\n\ndef _probe():\n    import pytest  # noqa\n")
    problems = undeclared_imports(package, PYPROJECT["project"]["dependencies"])
    assert len(problems) == 1 and problems[0].startswith("ssd6d/loss.py:") and "imports pytest" in problems[0]
    assert any(r.startswith("pytest") for r in PYPROJECT["project"]["optional-dependencies"]["dev"])
    assert undeclared_imports(package, [*PYPROJECT["project"]["dependencies"], "pytest>=7.4"]) == []


def test_every_package_folder_is_listed_for_the_wheel():
    """pyproject.toml lists the packages (a package-dir mapping needs them listed): a new ssd6d/ folder with an
    __init__.py that is not listed would be missing from a plain install."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    folders = {".".join(p.parent.relative_to(REPO).parts) for p in PACKAGE.rglob("__init__.py")}
    assert folders - listed == set(), "add them to [tool.setuptools] packages"
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"ssd6d.conf": "conf"}
    assert Path(CONF_DIR) == REPO / "conf"  # this test runs on the source tree (editable install)


def test_the_wheel_carries_modules_assets_and_every_config(tmp_path):
    pytest.importorskip("setuptools", reason="building the wheel needs setuptools in this environment")
    source = tmp_path / "src"  # a copy: building in the working tree would leave build/ there
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    for name in ("ssd6d", "conf"):
        shutil.copytree(REPO / name, source / name)
    (source / "ssd6d" / "assets" / "__pycache__").mkdir(exist_ok=True)  # as after a run: must stay out
    (source / "ssd6d" / "assets" / "__pycache__" / "stale.cpython-311.pyc").write_bytes(b"")
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
               str(tmp_path / "dist"), str(source)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "BuildBackendWarning" not in done.stderr, done.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("ssd6d-*.whl")
    files = set(zipfile.ZipFile(wheel).namelist())

    configs = {f"ssd6d/conf/{p.relative_to(REPO / 'conf').as_posix()}" for p in (REPO / "conf").rglob("*.yaml")}
    assert {"ssd6d/conf/train.yaml", "ssd6d/conf/detect.yaml", "ssd6d/conf/evaluate.yaml", "ssd6d/conf/synth.yaml",
            "ssd6d/conf/exp/tejani.yaml", "ssd6d/conf/hydra/launcher/slurm.yaml"} <= configs
    assert configs - files == set()
    modules = {p.relative_to(REPO).as_posix() for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    assert modules - files == set()
    assert "ssd6d/assets/checkpoints/lmo.pt" in files and "ssd6d/assets/lmo_demo/models/models_info.json" in files
    assert not [f for f in files if f.endswith(".pyc") or "__pycache__" in f]
    assert not [f for f in files if f.startswith(("tests/", "benchmarks/", "notebooks/", "conf/"))]
    requires = [line for line in zipfile.ZipFile(wheel).read(
        f"ssd6d-{PYPROJECT['project']['version']}.dist-info/METADATA").decode().splitlines()
        if line.startswith("Requires-Dist:")]
    assert any(line.startswith("Requires-Dist: opencv-python-headless") and "extra" not in line for line in requires)
