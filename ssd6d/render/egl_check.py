"""Check that a headless OpenGL (EGL) context can be created; print how to fix it when not.

Run as ``python -m ssd6d.render.egl_check``; exits non-zero when no context can be made.
"""

import os
import sys

FIX = (
    "Headless OpenGL through EGL is not available.\n"
    "  On Debian/Ubuntu install the Mesa EGL libraries:\n"
    "    apt-get install libegl1 libgl1-mesa-dri libegl-mesa0\n"
    "  and make sure PYOPENGL_PLATFORM=egl is set (the Makefile sets it)."
)


def main() -> int:
    try:
        import numpy as np
        import pyrender
        import trimesh

        scene = pyrender.Scene()
        tri = trimesh.Trimesh(vertices=[[0, 0, -1], [1, 0, -1], [0, 1, -1]], faces=[[0, 1, 2]])
        scene.add(pyrender.Mesh.from_trimesh(tri))
        scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=np.eye(4))
        renderer = pyrender.OffscreenRenderer(16, 16)
        _, depth = renderer.render(scene)
        renderer.delete()
    except Exception as err:  # noqa: BLE001 - any failure here means no usable context
        print(f"EGL check failed: {type(err).__name__}: {err}\n{FIX}", file=sys.stderr)
        return 1
    if not (depth > 0).any():
        print(f"EGL check failed: an EGL context was made but rendered nothing.\n{FIX}", file=sys.stderr)
        return 1
    print(f"EGL check: headless OpenGL works (PYOPENGL_PLATFORM={os.environ['PYOPENGL_PLATFORM']}).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
