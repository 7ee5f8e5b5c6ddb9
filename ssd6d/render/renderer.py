"""Headless rendering of meshes under (R, t, K): RGB, depth and per-instance masks, via pyrender + EGL.

This is the only module of ssd6d that imports pyrender / OpenGL.

Conventions:
- Meshes in metres; pose ``x_cam = R @ x_model + t`` (BOP ``cam_R_m2c`` / ``cam_t_m2c`` in metres).
- OpenCV camera (x right, y down, z forward), pinhole intrinsics ``K`` (3, 3), pixel centres at integer
  coordinates. pyrender's OpenGL camera (y up, looking along -z) is converted here and nowhere else.
- Outputs are numpy arrays: rgb (H, W, 3) float32 in [0, 1], depth (H, W) float32 metres (0 = background),
  masks (N, H, W) bool.

Processes: the GL context is created lazily on the first ``render()`` (or ``open()``) and belongs to the
process that made it. A forked child that inherits an opened Renderer cannot use it (pyrender + Mesa EGL
hang there), so that raises; create one Renderer per worker process (a Renderer that was never opened
may be inherited through fork, and a pickled Renderer arrives unopened).
"""

from __future__ import annotations

import contextlib
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from ssd6d.environment import before_gl_context  # also sets PYOPENGL_PLATFORM, LP_NUM_THREADS: see there
from ssd6d.render.lights import MAX_EXTRA_LIGHTS, LightSpec

if TYPE_CHECKING:
    from typing_extensions import Self

EGL_FIX = "apt-get install libegl1 libgl1-mesa-dri libegl-mesa0"
Z_NEAR = 0.02  # metres; with a 24-bit depth buffer this keeps depth steps < 0.1 mm at 5 m
Z_FAR = 10.0
MAX_MESH_EXTENT = 10.0  # metres; anything larger is almost surely a millimetre mesh
# OpenCV camera -> OpenGL camera: flip the y and z axes.
CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def _import_pyrender():
    """Import pyrender, turning a missing EGL / GL system library into a clear RuntimeError."""
    try:
        import pyrender
    except Exception as err:  # PyOpenGL raises assorted errors when libEGL / libGL cannot be loaded
        raise RuntimeError(_no_context_message(err)) from err
    return pyrender


def _no_context_message(err: Exception) -> str:
    platform = os.environ.get("PYOPENGL_PLATFORM")
    return (
        f"Cannot create a headless OpenGL context (PYOPENGL_PLATFORM={platform}): "
        f"{type(err).__name__}: {err}. Rendering needs the EGL library libEGL.so.1 and Mesa's GL drivers; "
        f"on Debian/Ubuntu: {EGL_FIX} (and PYOPENGL_PLATFORM=egl)."
    )


@dataclass
class RenderResult:
    """Render of N instances at image size (H, W).

    rgb: (H, W, 3) float32 in [0, 1], anti-aliased, black background; None when rendered with rgb=False.
    depth: (H, W) float32 camera-space z in metres, 0 on background (not anti-aliased:
        ``depth > 0`` is exactly the union of ``masks_visib``).
    masks_full: (N, H, W) bool, each instance's whole silhouette, ignoring the other instances.
    masks_visib: (N, H, W) bool, the visible part of each instance under mutual occlusion
        (disjoint across instances, each a subset of its ``masks_full``).
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    masks_full: np.ndarray
    masks_visib: np.ndarray = field(repr=False)


def _as_numpy(value, name: str) -> np.ndarray:
    """numpy or torch (any device, with or without grad) -> float64 numpy."""
    if hasattr(value, "detach"):  # torch.Tensor, without importing torch here
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from err


def gl_pose_from_cv(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """OpenCV model-to-camera poses -> model-to-OpenGL-camera 4x4 poses.

    R: (N, 3, 3), t: (N, 3) metres, x_cam = R @ x_model + t. Returns (N, 4, 4) float64.
    """
    poses = np.zeros((len(R), 4, 4))
    poses[:, :3, :3] = CV_TO_GL @ R
    poses[:, :3, 3] = t @ CV_TO_GL.T
    poses[:, 3, 3] = 1.0
    return poses


def _light_pose(direction_cv: Sequence[float]) -> np.ndarray:
    """4x4 pose (in the OpenGL camera frame) of a pyrender directional light, which shines along its -z."""
    d = CV_TO_GL @ np.asarray(direction_cv, dtype=float)
    z = -d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    return pose


def _seg_color(label: int) -> tuple[int, int, int]:
    """Instance label (1-based) -> exact 8-bit RGB colour for pyrender's SEG pass."""
    return (label & 255, (label >> 8) & 255, (label >> 16) & 255)


def _free_offscreen(gl) -> None:
    """Free a pyrender.OffscreenRenderer's GL objects and context.

    pyrender's own delete() calls eglTerminate, which kills every other context on the (shared, per-device)
    EGL display, i.e. every other Renderer of this process; this destroys only this one's context.
    """
    platform = gl._platform
    platform.make_current()
    gl._renderer.delete()
    if getattr(platform, "_egl_context", None) is not None:
        from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

        eglMakeCurrent(platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
        eglDestroyContext(platform._egl_display, platform._egl_context)
        platform._egl_context = platform._egl_display = None
    else:
        platform.delete_context()
    gl._renderer = gl._platform = None  # so its __del__ finds nothing left to delete


def _check_mesh(obj_id, mesh) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh of object {obj_id} must be a non-empty trimesh.Trimesh, got {mesh!r}")
    extent = float(np.max(mesh.extents))
    if extent > MAX_MESH_EXTENT:
        raise ValueError(
            f"mesh of object {obj_id} is {extent:.1f} units across; meshes must be in metres "
            f"(BOP models are in millimetres: scale them by 0.001)"
        )


class Renderer:
    """Offscreen renderer of a fixed set of meshes, reused for many poses.

    Renderer(meshes, width, height): meshes {obj_id: trimesh.Trimesh in metres}; vertex colours and
    textures are kept. The meshes become pyrender meshes here, once; they are uploaded to the GPU on the
    first render and stay there. The GL context is created on the first ``render()`` / ``open()``, in
    the calling process, and reused. Change the image size with ``resize(width, height)``.
    Use as a context manager or call ``close()``.
    """

    def __init__(self, meshes: Mapping[int, trimesh.Trimesh], width: int, height: int):
        if not meshes:
            raise ValueError("Renderer needs at least one mesh")
        for obj_id, mesh in meshes.items():
            _check_mesh(obj_id, mesh)
        self._trimeshes = {int(k): v for k, v in meshes.items()}
        self._check_size(width, height)
        self.width, self.height = int(width), int(height)
        pyrender = _import_pyrender()
        self._pyrender = pyrender
        self._scene = pyrender.Scene(bg_color=(0.0, 0.0, 0.0, 0.0), ambient_light=np.zeros(3))
        # One permanent node per object keeps every mesh in the scene, so pyrender never deletes and
        # re-uploads its buffers; meshes not being rendered are switched off with is_visible.
        self._anchors = {}
        for obj_id, mesh in self._trimeshes.items():
            # pyrender cannot smooth-shade face colours; everything else uses the vertex normals.
            smooth = mesh.visual.kind != "face"
            pr_mesh = pyrender.Mesh.from_trimesh(mesh, smooth=smooth)
            self._anchors[obj_id] = self._scene.add(pr_mesh, name=f"obj_{obj_id}")
        self._extra_nodes: dict[int, list] = {k: [] for k in self._trimeshes}  # repeated instances
        self._camera_node = self._scene.add(
            pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=Z_NEAR, zfar=Z_FAR), pose=np.eye(4)
        )
        self._light_node = self._scene.add(pyrender.DirectionalLight())
        self._own_materials = {primitive: (primitive.material.metallicFactor, primitive.material.roughnessFactor)
                               for anchor in self._anchors.values() for primitive in anchor.mesh.primitives}
        self._extra_light_nodes = [self._scene.add(pyrender.DirectionalLight(intensity=0.0))
                                   for _ in range(MAX_EXTRA_LIGHTS)]
        self._gl = None  # pyrender.OffscreenRenderer, created lazily
        self._gl_pid = None  # the process that owns the context

    @staticmethod
    def _check_size(width, height) -> None:
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"image size must be positive, got width={width}, height={height}")

    # ----- lifecycle -------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """Whether a GL context has been created (by this or a parent process)."""
        return self._gl is not None

    def open(self) -> Self:
        """Create the GL context now (otherwise the first render does). Returns self."""
        if self._gl is not None:
            self._check_process()
            return self
        before_gl_context()
        try:
            self._gl = self._pyrender.OffscreenRenderer(self.width, self.height)
        except Exception as err:
            raise RuntimeError(_no_context_message(err)) from err
        self._gl_pid = os.getpid()
        return self

    def _check_process(self) -> None:
        if self._gl_pid != os.getpid():
            raise RuntimeError(
                f"this Renderer's GL context was created in process {self._gl_pid} and cannot be used in "
                f"process {os.getpid()} (pyrender + EGL hang in forked children): create a Renderer per "
                "worker process (e.g. in the worker's init function), or do not render before forking"
            )

    def close(self) -> None:
        """Free the GL context; the Renderer can be reopened. In a process other than the one that made
        the context it does nothing (the context is not this process's to free)."""
        if self._gl is None or self._gl_pid != os.getpid():
            return
        _free_offscreen(self._gl)  # also frees the meshes' GPU buffers; a reopen uploads them again
        self._gl = None
        self._gl_pid = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):  # at interpreter shutdown the GL library may be gone
            self.close()

    def __getstate__(self):
        # Only the trimesh meshes and size travel (e.g. to spawned workers); the receiver opens its own context.
        return {"meshes": self._trimeshes, "width": self.width, "height": self.height}

    def __setstate__(self, state):
        self.__init__(state["meshes"], state["width"], state["height"])

    def resize(self, width: int, height: int) -> None:
        """Change the image size of later renders (the context and uploaded meshes are kept)."""
        self._check_size(width, height)
        self.width, self.height = int(width), int(height)
        if self._gl is not None:
            self._gl.viewport_width, self._gl.viewport_height = self.width, self.height

    # ----- rendering ---------------------------------------------------------------------------------
    def render(
        self, obj_ids: Sequence[int], R, t, K, light: LightSpec | None = None, rgb: bool = True
    ) -> RenderResult:
        """Render N instances together.

        obj_ids: N object ids (keys of the meshes; repeats allowed). R: (N, 3, 3), t: (N, 3) metres,
        K: (3, 3), numpy or torch. light: None = the deterministic ``LightSpec()``. rgb=False skips the
        shaded pass (result.rgb is None) when only depth and masks are needed.
        Instances behind the camera or outside the image get empty masks.
        """
        obj_ids = [int(i) for i in obj_ids]
        R, t, K = self._check_inputs(obj_ids, R, t, K)
        self.open()
        self._check_process()
        self._set_camera(K)
        if rgb:  # depth and masks need no light
            self._set_light(light if light is not None else LightSpec())
        nodes = self._place_instances(obj_ids, gl_pose_from_cv(R, t))
        try:
            return self._render_passes(nodes, rgb)
        finally:
            self._remove_extra_nodes()

    def _check_inputs(self, obj_ids, R, t, K):
        R, t, K = _as_numpy(R, "R"), _as_numpy(t, "t"), _as_numpy(K, "K")
        n = len(obj_ids)
        if R.shape != (n, 3, 3) or t.shape != (n, 3):
            raise ValueError(
                f"for {n} obj_ids expected R (N, 3, 3) and t (N, 3), got R {R.shape}, t {t.shape}"
            )
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        unknown = sorted(set(obj_ids) - set(self._trimeshes))
        if unknown:
            raise ValueError(f"unknown object ids {unknown}; this Renderer has {sorted(self._trimeshes)}")
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.isfinite(K).all()):
            raise ValueError("R, t and K must be finite")
        return R, t, K

    def _set_camera(self, K: np.ndarray) -> None:
        camera = self._camera_node.camera
        camera.fx, camera.fy = K[0, 0], K[1, 1]
        # OpenCV puts pixel centres at integer coordinates, OpenGL at half-integers.
        camera.cx, camera.cy = K[0, 2] + 0.5, K[1, 2] + 0.5

    def _set_light(self, light: LightSpec) -> None:
        self._scene.ambient_light = np.full(3, light.ambient)
        self._light_node.light.intensity = light.intensity
        self._light_node.light.color = np.asarray(light.color, dtype=float)
        self._scene.set_pose(self._light_node, _light_pose(light.direction))
        for k, node in enumerate(self._extra_light_nodes):  # unused ones stay in the scene, switched off
            direction, intensity, color = light.extra[k] if k < len(light.extra) else ((0, 0, 1), 0.0, (1, 1, 1))
            node.light.intensity, node.light.color = intensity, np.asarray(color, dtype=float)
            self._scene.set_pose(node, _light_pose(direction))
        for primitive, (metallic, roughness) in self._own_materials.items():  # uniforms: no re-upload
            primitive.material.metallicFactor = metallic if light.metallic is None else light.metallic
            primitive.material.roughnessFactor = roughness if light.roughness is None else light.roughness

    def _place_instances(self, obj_ids: list[int], poses_gl: np.ndarray) -> list:
        """Pose one node per instance: each object's anchor first, then extra nodes for repeats."""
        used = Counter()
        nodes = []
        for obj_id, pose in zip(obj_ids, poses_gl):
            k = used[obj_id]
            used[obj_id] += 1
            if k == 0:
                node = self._anchors[obj_id]
            else:
                extras = self._extra_nodes[obj_id]
                if len(extras) < k:
                    extras.append(self._pyrender.Node(mesh=self._anchors[obj_id].mesh))
                node = extras[k - 1]
                self._scene.add_node(node)
            self._scene.set_pose(node, pose)
            nodes.append(node)
        for obj_id, anchor in self._anchors.items():
            anchor.mesh.is_visible = obj_id in used
        return nodes

    def _remove_extra_nodes(self) -> None:
        for extras in self._extra_nodes.values():
            for node in extras:
                if node in self._scene.nodes:
                    self._scene.remove_node(node)

    def _render_passes(self, nodes: list, with_rgb: bool) -> RenderResult:
        """1 shaded pass (rgb), 1 label pass (visible masks + depth), 1 depth pass per instance (full masks).

        Visible masks come from pyrender's SEG pass with one exact colour per instance: the z-buffer
        resolves occlusion, so no depth tolerance is needed. SEG passes draw only the nodes in their
        seg_node_map and without multisampling, so a single-node SEG | DEPTH_ONLY pass gives that
        instance's full silhouette pixel-for-pixel consistent with the label pass.
        """
        flags = self._pyrender.RenderFlags
        no_cull = flags.SKIP_CULL_FACES  # silhouettes must not depend on the meshes' face winding
        rgb = None
        if with_rgb:
            color, _ = self._gl.render(self._scene, flags=no_cull)
            rgb = color.astype(np.float32) / 255.0
        elif len(nodes) == 1:  # one instance, no colour: its depth pass is everything (a quarter of the cost)
            depth = self._gl.render(self._scene, flags=flags.SEG | flags.DEPTH_ONLY | no_cull,
                                    seg_node_map={nodes[0]: (255, 255, 255)})
            mask = depth[None] > 0
            return RenderResult(None, np.ascontiguousarray(depth, dtype=np.float32), mask, mask.copy())
        seg_map = {node: _seg_color(i + 1) for i, node in enumerate(nodes)}
        labels_rgb, depth = self._gl.render(self._scene, flags=flags.SEG | no_cull, seg_node_map=seg_map)
        labels = labels_rgb.astype(np.int64) @ np.array([1, 256, 65536])
        n = len(nodes)
        masks_visib = labels[None] == np.arange(1, n + 1)[:, None, None]
        if n <= 1:  # nothing can occlude a single instance
            masks_full = masks_visib.copy()
        else:
            masks_full = np.stack(
                [
                    self._gl.render(
                        self._scene,
                        flags=flags.SEG | flags.DEPTH_ONLY | no_cull,
                        seg_node_map={node: (255, 255, 255)},
                    )
                    > 0
                    for node in nodes
                ]
            )
        return RenderResult(
            rgb=rgb,
            depth=np.ascontiguousarray(depth, dtype=np.float32),
            masks_full=masks_full,
            masks_visib=masks_visib,
        )
