"""The OpenGL/threads environment (``ssd6d.environment``) holds whatever order the modules are imported in, and
its default CPU threads leave out the cores other work keeps busy.

Each case runs in a fresh interpreter without PYOPENGL_PLATFORM / LP_NUM_THREADS set. The orders are the
ones that used to matter: rendering before the refinement's first forward-mode Jacobian (torch then
imported triton after an EGL context existed: a segfault), and the renderer imported before anything
had set PYOPENGL_PLATFORM.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

RENDER = """
import numpy as np, trimesh
from ssd6d.render.renderer import Renderer
renderer = Renderer({1: trimesh.creation.box((0.1, 0.1, 0.1))}, 64, 48)
K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
assert renderer.render([1], np.eye(3)[None], np.array([[0, 0, 0.5]]), K).masks_visib.sum() > 100
"""
JACOBIAN = """
import torch
from torch.func import jacfwd
assert torch.allclose(jacfwd(torch.sin)(torch.zeros(3)), torch.eye(3))
"""
ENVIRONMENT = """
import os
assert os.environ["PYOPENGL_PLATFORM"] == "egl" and os.environ["LP_NUM_THREADS"] == "0", dict(os.environ)
"""


def run_fresh(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "LP_NUM_THREADS")}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], check=False, env=env, capture_output=True,
                          text=True, timeout=300)


# Each order is a fresh interpreter importing torch (~7 s): the first stays in the default suite, the others are slow.
@pytest.mark.parametrize("before, after", [
    # rendering in a process that imports the refinement (torch._dynamo, triton) only afterwards
    pytest.param([], ["ssd6d.refine"], id="render-then-refine"),
    # the network (timm imports torch._dynamo too)
    pytest.param([], ["ssd6d.pipeline"], id="render-then-network", marks=pytest.mark.slow),
    pytest.param(["ssd6d.detect", "ssd6d.data.synthetic_scenes"], ["ssd6d.refine.robust_lm"], id="entry-point-first",
                 marks=pytest.mark.slow),
])
def test_render_then_refine_works_in_any_import_order(before, after):
    imports = lambda names: "".join(f"import {name}\n" for name in names)
    code = imports(before) + RENDER + ENVIRONMENT + imports(after) + JACOBIAN + "print('done')"
    result = run_fresh(code)
    assert result.returncode == 0 and result.stdout.strip().endswith("done"), (
        f"exit {result.returncode} (-11: segfault)\n{result.stderr[-2000:]}")


def test_a_users_own_values_win():
    code = "import os; os.environ['LP_NUM_THREADS'] = '2'\nimport ssd6d.render\nprint(os.environ['LP_NUM_THREADS'])"
    assert run_fresh(code).stdout.strip() == "2"


def test_default_threads_leave_out_the_cores_other_work_keeps_busy(monkeypatch):
    from ssd6d import environment

    measured = environment.busy_cores
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(environment, "allowed_cores", lambda: [0, 1, 2, 3])
    monkeypatch.setattr(environment, "busy_cores", lambda cores: 1.6)
    assert environment.default_threads() == 2
    monkeypatch.setattr(environment, "busy_cores", lambda cores: 7.0)
    assert environment.default_threads() == 1  # never none
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert environment.default_threads() == 3  # the user's own value wins
    monkeypatch.setattr(environment, "core_times", lambda cores: None)  # no /proc/stat: nothing known busy
    assert measured([0], seconds=0.01) == 0.0


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs Linux CPU affinity")
def test_a_process_spinning_on_a_core_counts_as_busy_and_this_ones_threads_do_not():
    from ssd6d.environment import allowed_cores, busy_cores

    core = allowed_cores()[0]
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        os.sched_setaffinity(spinner.pid, {core})
        time.sleep(0.2)
        assert busy_cores([core], seconds=0.5) > 0.8
    finally:
        spinner.kill()
        spinner.wait()
    assert 1 <= len(allowed_cores()) <= (os.cpu_count() or 1)


def test_threads_must_be_a_positive_integer():
    from ssd6d.environment import use_threads

    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match="threads must be a positive integer or null"):
            use_threads(bad)
