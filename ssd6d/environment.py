"""The process environment ssd6d needs, set in one place.

``ssd6d/__init__.py`` imports this module before anything else, so ``import ssd6d.<any module>`` sets it
before pyrender, PyOpenGL or Mesa are loaded, whatever the import order. A user's own values win.

- ``PYOPENGL_PLATFORM=egl``: PyOpenGL picks its backend when it is first imported; EGL renders headless.
- ``LP_NUM_THREADS=0``: Mesa's software rasteriser (llvmpipe) renders with a thread pool created with the
  first context. A process forked after that inherits the GL state but not the threads, and even a context
  of its own hangs on its first read-back (DataLoader workers, multiprocessing pools). With 0 it rasterises
  in the calling thread, so forked children that open their own Renderer work; parallelism comes from
  worker processes instead.
- ``before_gl_context()``: importing triton after an EGL context exists segfaults the process (Mesa EGL +
  triton 3.8), and torch imports it lazily with ``torch._dynamo`` (e.g. on the first ``torch.func.jacfwd``
  of the refinement). ``ssd6d.render`` calls this before it creates a context. It is not done at import:
  it costs ~2 s, and most processes that import ssd6d never render.
- ``use_threads(threads)``: torch's intra-op CPU threads (``detect threads=``, ``load_detector(threads=)``,
  ``train torch_threads=``). A thread on a core another process keeps busy holds up every parallel region
  it takes part in: on two cores with one busy, a frame took 221 s with torch's default two threads and
  10.8 s with one. So the default (``default_threads``) is the cores the process may use
  (``os.sched_getaffinity``) less those busy with other work when it starts; ``OMP_NUM_THREADS``, when set,
  wins, as torch itself reads it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

GL_ENVIRONMENT = {"PYOPENGL_PLATFORM": "egl", "LP_NUM_THREADS": "0"}

for _name, _value in GL_ENVIRONMENT.items():
    os.environ.setdefault(_name, _value)


def before_gl_context() -> None:
    """Import what must never be imported after an EGL context exists (torch._dynamo and its triton)."""
    import torch._dynamo  # noqa: F401


def use_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads to ``threads`` (None: ``default_threads()``); returns the number set."""
    import torch  # here, not at import: ``import ssd6d`` loads no torch

    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be a positive integer or null (the cores not busy), got {threads!r}")
    torch.set_num_threads(threads or default_threads())
    return torch.get_num_threads()


def default_threads() -> int:
    """``OMP_NUM_THREADS`` when set; else the cores this process may use less the ones other processes keep
    busy now (at least 1)."""
    if os.environ.get("OMP_NUM_THREADS", "").isdigit():
        return max(1, int(os.environ["OMP_NUM_THREADS"]))
    cores = allowed_cores()
    return max(1, len(cores) - round(busy_cores(cores)))


def allowed_cores() -> list[int]:
    """The CPU cores this process may run on (its affinity: taskset, cgroup cpusets)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def busy_cores(cores: list[int], seconds: float = 0.2) -> float:
    """How many of ``cores`` other processes kept busy over the next ``seconds`` (Linux's /proc/stat; this
    process's own threads not counted); 0.0 where /proc/stat cannot be read."""
    before, own_before = core_times(cores), time.process_time()
    time.sleep(seconds)
    after, own = core_times(cores), time.process_time() - own_before
    if before is None or after is None:
        return 0.0
    ticks = {core: [a - b for a, b in zip(after[core], before[core])] for core in cores}
    # /proc/stat: user nice system idle iowait ...; idle and iowait are the core's time with nothing to run
    busy = sum(1.0 - (t[3] + t[4]) / max(sum(t), 1) for t in ticks.values())
    return max(0.0, busy - own / seconds)


def core_times(cores: list[int]) -> dict[int, list[int]] | None:
    """Each core's cumulative /proc/stat times (user, nice, system, idle, iowait, ...), None if unreadable."""
    try:
        lines = Path("/proc/stat").read_text().splitlines()
    except OSError:
        return None
    times = {int(f[0][3:]): [int(x) for x in f[1:]] for f in map(str.split, lines)
             if f and f[0].startswith("cpu") and f[0][3:].isdigit()}
    return times if all(core in times for core in cores) else None
