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
"""

from __future__ import annotations

import os

GL_ENVIRONMENT = {"PYOPENGL_PLATFORM": "egl", "LP_NUM_THREADS": "0"}

for _name, _value in GL_ENVIRONMENT.items():
    os.environ.setdefault(_name, _value)


def before_gl_context() -> None:
    """Import what must never be imported after an EGL context exists (torch._dynamo and its triton)."""
    import torch._dynamo  # noqa: F401
