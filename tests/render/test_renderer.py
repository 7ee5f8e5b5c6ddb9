"""Renderer against independent references: analytic projections, cv2.projectPoints, trimesh ray casting,
BOP's ground-truth boxes on real LM-O frames; plus occlusion, lighting, process and input handling."""

import json
import multiprocessing
import os
import pickle
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from ssd6d.render.lights import LightSpec, random_light
from ssd6d.render.renderer import Renderer

W, H = 160, 120
K = np.array([[200.0, 0.0, 80.3], [0.0, 210.0, 59.6], [0.0, 0.0, 1.0]])
BOX = trimesh.creation.box(extents=(0.06, 0.04, 0.02))  # metres, centred at the origin


@pytest.fixture(scope="module")
def renderer():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    with Renderer({1: BOX, 2: sphere}, W, H) as r:
        yield r


def box_of(mask):
    """(xmin, ymin, xmax, ymax) pixel indices of a non-empty mask."""
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()])


def test_fronto_parallel_face_mask_and_depth_are_exact(renderer):
    # R = I and the box straddles the optical axis, so the silhouette is exactly the front face
    # (z = t_z - 0.01): pixels whose centres lie inside its projected rectangle, at a known depth.
    t = np.array([0.004, -0.003, 0.5])
    res = renderer.render([1], np.eye(3)[None], t[None], K)
    z_front = t[2] - 0.01
    u = K[0, 0] * (t[0] + np.array([-0.03, 0.03])) / z_front + K[0, 2]
    v = K[1, 1] * (t[1] + np.array([-0.02, 0.02])) / z_front + K[1, 2]
    assert min(abs(np.r_[u, v] - np.round(np.r_[u, v]))) > 0.1  # no edge near a pixel centre
    cols, rows = np.arange(W), np.arange(H)
    expected = ((rows > v[0]) & (rows < v[1]))[:, None] & ((cols > u[0]) & (cols < u[1]))[None, :]
    np.testing.assert_array_equal(res.masks_full[0], expected)
    np.testing.assert_allclose(res.depth[expected], z_front, atol=1e-4)
    assert (res.depth[~expected] == 0).all()


@pytest.mark.parametrize(
    "euler_deg, t", [((20, 30, 10), (0.02, -0.01, 0.6)), ((-60, 15, 140), (-0.05, 0.03, 0.3))]
)
def test_mask_box_matches_projected_vertices(renderer, euler_deg, t):
    R = Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    res = renderer.render([1], R[None], np.array(t)[None], K)
    uv, _ = cv2.projectPoints(BOX.vertices, cv2.Rodrigues(R)[0], np.array(t), K, None)
    projected = np.r_[uv[:, 0].min(0), uv[:, 0].max(0)]
    # Pixels are drawn when their centres are inside the projected hull, so each mask extreme lies inside
    # the projected one, by < 1 px at a blunt corner and a little more at a sharp one.
    delta = (box_of(res.masks_full[0]) - projected) * np.array([1, 1, -1, -1])
    assert ((delta >= 0) & (delta < 2.0)).all(), delta


def test_depth_matches_ray_box_intersection(renderer):
    # Reference: slab-method entry point of each pixel's ray into the box, in the box's own frame.
    R = Rotation.from_euler("zyx", [35, -20, 50], degrees=True).as_matrix()
    t = np.array([0.01, 0.02, 0.4])
    res = renderer.render([1], R[None], t[None], K)
    inner = cv2.erode(res.masks_full[0].astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    ys, xs = np.nonzero(inner)
    pick = np.random.default_rng(0).choice(len(xs), size=25, replace=False)
    rays = np.stack([xs[pick], ys[pick], np.ones(25)], axis=1) @ np.linalg.inv(K).T  # camera rays, z = 1
    origin, directions = -R.T @ t, rays @ R  # in the box frame (x_model = R^T (x_cam - t))
    half = BOX.extents / 2
    slabs = (np.stack([-half, half])[:, None] - origin) / directions  # (2, 25, 3) ray params at the planes
    entry = slabs.min(0).max(1)  # ray parameter = camera z, since the rays have z = 1
    assert (entry < slabs.max(0).min(1)).all()  # every picked ray does hit the box
    np.testing.assert_allclose(res.depth[ys[pick], xs[pick]], entry, atol=2e-4)


def test_mutual_occlusion():
    front_box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    with Renderer({1: BOX, 2: front_box}, W, H) as r:
        R = np.stack([np.eye(3), np.eye(3)])
        # Object 2 in front, covering object 1's right part.
        t = np.array([[0.0, 0.0, 0.6], [0.015, 0.0, 0.4]])
        res = r.render([1, 2], R, t, K)
        back, front = res.masks_full
        overlap = back & front
        assert overlap.sum() > 50 and (back & ~front).sum() > 50
        np.testing.assert_array_equal(res.masks_visib[0], back & ~front)
        np.testing.assert_array_equal(res.masks_visib[1], front)
        np.testing.assert_array_equal(res.depth > 0, back | front)
        np.testing.assert_allclose(res.depth[overlap], 0.38, atol=1e-4)  # the front box's front face
        # Full silhouettes equal single-object renders; instance order does not matter.
        alone = r.render([1], R[:1], t[:1], K)
        np.testing.assert_array_equal(alone.masks_full[0], back)
        swapped = r.render([2, 1], R[::-1], t[::-1], K)
        np.testing.assert_array_equal(swapped.masks_visib[::-1], res.masks_visib)


def test_repeated_object_instances(renderer):
    t = np.array([[-0.02, 0.0, 0.5], [0.02, 0.0, 0.45]])
    res = renderer.render([2, 2], np.stack([np.eye(3)] * 2), t, K)
    assert res.masks_full.sum((1, 2)).min() > 100
    np.testing.assert_array_equal(res.masks_visib[0], res.masks_full[0] & ~res.masks_full[1])
    # The extra node of the repeat is gone in the next render.
    single = renderer.render([2], np.eye(3)[None], t[:1], K)
    np.testing.assert_array_equal(single.depth > 0, res.masks_full[0])


def test_behind_camera_and_off_image_give_empty_masks(renderer):
    t = np.array([[0.0, 0.0, -0.5], [5.0, 0.0, 0.5], [0.0, 0.0, 0.5]])
    res = renderer.render([1, 2, 1], np.stack([np.eye(3)] * 3), t, K)
    assert res.masks_full.shape == res.masks_visib.shape == (3, H, W)
    assert res.masks_full.sum((1, 2)).tolist()[:2] == [0, 0] and res.masks_full[2].any()
    empty = renderer.render([], np.zeros((0, 3, 3)), np.zeros((0, 3)), K)
    assert empty.masks_full.shape == (0, H, W) and not empty.depth.any()


def test_output_types_and_torch_inputs(renderer):
    R = Rotation.from_euler("x", 30, degrees=True).as_matrix()[None]
    t = np.array([[0.0, 0.01, 0.4]])
    res = renderer.render([2], R, t, K)
    assert res.rgb.dtype == np.float32 and res.rgb.shape == (H, W, 3)
    assert 0.0 <= res.rgb.min() and res.rgb.max() <= 1.0
    assert res.depth.dtype == np.float32 and res.masks_full.dtype == res.masks_visib.dtype == bool
    from_torch = renderer.render(
        torch.tensor([2]),
        torch.from_numpy(R).float().requires_grad_(),
        torch.from_numpy(t).float(),
        torch.from_numpy(K).float(),
    )
    np.testing.assert_array_equal(from_torch.masks_full, res.masks_full)
    assert renderer.render([2], R, t, K, rgb=False).rgb is None


def test_light_direction_and_determinism(renderer):
    t = np.array([[0.0, 0.0, 0.5]])
    args = ([1], np.eye(3)[None], t, K)
    lit = renderer.render(*args, light=LightSpec(ambient=0.0, direction=(0, 0, 1)))
    mask = lit.masks_visib[0]
    assert lit.rgb[mask].mean() > 0.3  # the face towards the camera is lit from the camera side...
    from_behind = renderer.render(*args, light=LightSpec(ambient=0.0, direction=(0, 0, -1)))
    assert from_behind.rgb[mask].max() < 0.05  # ...and unlit by a light shining towards the camera
    np.testing.assert_array_equal(renderer.render(*args).rgb, renderer.render(*args).rgb)
    light_a, light_b = random_light(np.random.default_rng(3)), random_light(np.random.default_rng(3))
    assert light_a == light_b and light_a != random_light(np.random.default_rng(4))
    lights = [random_light(np.random.default_rng(s)) for s in range(20)]
    assert all(light.direction[2] > np.cos(np.radians(71)) for light in lights)  # from the camera's side
    assert not np.array_equal(renderer.render(*args, light=lights[0]).rgb, renderer.render(*args).rgb)


def test_textured_mesh_keeps_its_texture():
    quad = trimesh.creation.box(extents=(0.05, 0.05, 0.01))
    texture = Image.fromarray(np.tile(np.array([230, 20, 20], np.uint8), (4, 4, 1)))
    uv = quad.vertices[:, :2] / 0.05 + 0.5
    quad.visual = trimesh.visual.TextureVisuals(uv=uv, image=texture)
    with Renderer({7: quad}, W, H) as r:
        res = r.render([7], np.eye(3)[None], np.array([[0.0, 0.0, 0.4]]), K)
    mean = res.rgb[res.masks_visib[0]].mean(0)
    assert mean[0] > 0.3 and mean[0] > 3 * mean[1] and mean[0] > 3 * mean[2]


def test_resize_and_reopen():
    t = np.array([[0.0, 0.0, 0.5]])
    with Renderer({1: BOX}, 64, 48) as small_first:
        small_first.render([1], np.eye(3)[None], t, K)
        small_first.resize(W, H)
        resized = small_first.render([1], np.eye(3)[None], t, K)
        small_first.close()
        reopened = small_first.render([1], np.eye(3)[None], t, K)
    with Renderer({1: BOX}, W, H) as direct:
        expected = direct.render([1], np.eye(3)[None], t, K)
    assert resized.depth.shape == (H, W)
    np.testing.assert_array_equal(resized.masks_full, expected.masks_full)
    np.testing.assert_array_equal(reopened.masks_full, expected.masks_full)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="millimetres"):
        Renderer({1: BOX.copy().apply_scale(1000.0)}, W, H)
    with pytest.raises(ValueError, match="at least one mesh"):
        Renderer({}, W, H)
    r = Renderer({1: BOX}, W, H)
    with pytest.raises(ValueError, match=r"unknown object ids \[9\]"):
        r.render([9], np.eye(3)[None], np.zeros((1, 3)), K)
    with pytest.raises(ValueError, match=r"R \(N, 3, 3\)"):
        r.render([1, 1], np.eye(3)[None], np.zeros((1, 3)), K)
    with pytest.raises(ValueError, match=r"K must be \(3, 3\)"):
        r.render([1], np.eye(3)[None], np.zeros((1, 3)), K[None, None])
    with pytest.raises(ValueError, match="direction"):
        LightSpec(direction=(0, 0, 0))
    assert not r.is_open  # validation happens before any context is made


def _render_in_child(renderer, queue):
    for _ in range(2):  # close() in the child must not make it usable there
        try:
            renderer.render([1], np.eye(3)[None], np.array([[0.0, 0.0, 0.5]]), K)
            queue.put("rendered")
        except RuntimeError as err:
            queue.put(str(err))
        renderer.close()


def test_context_is_lazy_and_bound_to_its_process():
    r = Renderer({1: BOX}, W, H)
    assert not r.is_open  # construction makes no GL context
    r.render([1], np.eye(3)[None], np.array([[0.0, 0.0, 0.5]]), K)
    assert r.is_open
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_render_in_child, args=(r, queue))
    child.start()
    messages = [queue.get(timeout=30) for _ in range(2)]
    child.join(timeout=30)
    assert all("create a Renderer per worker process" in m for m in messages), messages
    assert r.is_open  # the child's close() left the parent's context alone
    # A pickled Renderer arrives unopened (e.g. in a spawned worker) and renders the same.
    copy = pickle.loads(pickle.dumps(r))
    assert not copy.is_open
    np.testing.assert_array_equal(
        copy.render([1], np.eye(3)[None], np.array([[0.0, 0.0, 0.5]]), K).masks_full,
        r.render([1], np.eye(3)[None], np.array([[0.0, 0.0, 0.5]]), K).masks_full,
    )
    r.close()
    copy.close()


def _run_python(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        check=False,
        capture_output=True,
        text=True,
        timeout=90,
        env={**os.environ, **env},
    )


def test_unopened_renderer_works_in_forked_children():
    # A fresh interpreter, so no EGL context exists before the fork (this pytest process has several).
    code = """
        import multiprocessing, numpy as np, trimesh
        from ssd6d.render.renderer import Renderer
        K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
        r = Renderer({1: trimesh.creation.box(extents=(0.05, 0.05, 0.05))}, 64, 48)
        def work(q):
            q.put(int(r.render([1], np.eye(3)[None], np.array([[0, 0, 0.5]]), K).masks_full.sum()))
        ctx = multiprocessing.get_context("fork")
        q = ctx.Queue()
        procs = [ctx.Process(target=work, args=(q,)) for _ in range(2)]
        [p.start() for p in procs]
        counts = [q.get(timeout=40) for _ in procs]
        [p.join(timeout=10) for p in procs]
        parent = int(r.render([1], np.eye(3)[None], np.array([[0, 0, 0.5]]), K).masks_full.sum())
        print(counts, parent)
    """
    out = _run_python(code)
    assert out.returncode == 0, out.stderr
    counts, parent = out.stdout.strip().rsplit(" ", 1)
    assert json.loads(counts) == [int(parent)] * 2 and int(parent) > 0


def test_missing_gl_library_gives_the_fix():
    code = """
        import trimesh
        from ssd6d.render.renderer import Renderer
        Renderer({1: trimesh.creation.box(extents=(0.05, 0.05, 0.05))}, 8, 8).open()
    """
    out = _run_python(code, PYOPENGL_PLATFORM="osmesa")  # OSMesa is not installed: no library to load
    assert out.returncode != 0
    assert (
        "RuntimeError" in out.stderr and "apt-get install libegl1 libgl1-mesa-dri libegl-mesa0" in out.stderr
    )


# ----- real data: LM-O test scene 2 at its ground-truth poses ------------------------------------------------
@pytest.fixture(scope="module")
def lmo_scene(lmo_dir):
    scene_dir = lmo_dir / "test" / "000002"
    gt = json.loads((scene_dir / "scene_gt.json").read_text())
    info = json.loads((scene_dir / "scene_gt_info.json").read_text())
    cams = json.loads((scene_dir / "scene_camera.json").read_text())
    obj_ids = sorted({inst["obj_id"] for frame in gt.values() for inst in frame})
    meshes = {i: trimesh.load(lmo_dir / "models" / f"obj_{i:06d}.ply").apply_scale(0.001) for i in obj_ids}
    with Renderer(meshes, 640, 480) as r:
        yield r, gt, info, cams


def box_iou(a, b):
    """IoU of xyxy boxes with exclusive max corners."""
    inter = np.prod(np.clip(np.minimum(a[2:], b[2:]) - np.maximum(a[:2], b[:2]), 0, None))
    return inter / (np.prod(a[2:] - a[:2]) + np.prod(b[2:] - b[:2]) - inter)


def test_lmo_full_silhouette_boxes_match_bop_bbox_obj(lmo_scene):
    r, gt, info, cams = lmo_scene
    ious = []
    for frame, instances in gt.items():
        K_frame = np.array(cams[frame]["cam_K"]).reshape(3, 3)
        R = np.array([inst["cam_R_m2c"] for inst in instances]).reshape(-1, 3, 3)
        t = np.array([inst["cam_t_m2c"] for inst in instances]) * 0.001  # mm -> m
        res = r.render([inst["obj_id"] for inst in instances], R, t, K_frame, rgb=False)
        for mask, inst_info in zip(res.masks_full, info[frame]):
            # BOP's x, y, w, h has w = x_max - x_min of the mask pixels (no +1), and it is measured on a
            # padded canvas: clip it to the image we render. Both boxes get exclusive max corners.
            x, y, w, h = inst_info["bbox_obj"]
            if w < 0 or x > 639 or y > 479 or x + w < 0 or y + h < 0:  # none of it inside the image
                assert not mask.any()
                continue
            bop_box = np.array([x, y, x + w, y + h])
            if (bop_box >= 0).all() and (bop_box[2:] <= [639, 479]).all():
                # Inside the image the boxes agree to the pixel; BOP's renderer puts pixel centres at
                # half-integers (OpenCV: integers), so its boxes sit ~0.5 px up-left of ours on average.
                assert np.abs(box_of(mask) - bop_box).max() <= 2
            bop_box = np.clip(bop_box, 0, [639, 479, 639, 479])
            ious.append(box_iou(box_of(mask) + np.array([0, 0, 1, 1]), bop_box + np.array([0, 0, 1, 1])))
        assert not (res.masks_visib & ~res.masks_full).any()
    print(
        f"LM-O scene 2 bbox_obj IoU over {len(ious)} instances: mean {np.mean(ious):.4f}, min {np.min(ious):.4f}"
    )
    assert len(ious) >= 100
    assert np.mean(ious) >= 0.9 and np.min(ious) >= 0.7


def test_extra_lights_and_material_jitter_change_the_shading():
    t, R = np.array([[0.0, 0.0, 0.4]]), np.eye(3)[None]
    with Renderer({1: BOX}, W, H) as renderer:
        base = renderer.render([1], R, t, K, light=LightSpec(ambient=0.1, intensity=1.0))
        mask = base.masks_visib[0]
        second = ((0.0, 0.0, 1.0), 2.0, (1.0, 0.2, 0.2))  # a red light from the camera
        lit = renderer.render([1], R, t, K, light=LightSpec(ambient=0.1, intensity=1.0, extra=(second,)))
        gain = lit.rgb[mask].mean(0) - base.rgb[mask].mean(0)
        assert gain[0] > 0.05 and gain[0] > 3 * max(gain[1], gain[2], 1e-3)  # the red one adds mostly red
        glossy = renderer.render([1], R, t, K, light=LightSpec(ambient=0.1, intensity=1.0, metallic=0.0,
                                                                  roughness=0.2))
        assert np.abs(glossy.rgb[mask] - base.rgb[mask]).mean() > 0.01
        # the next render without them is the base render again (lights off, materials restored)
        np.testing.assert_array_equal(renderer.render([1], R, t, K, light=LightSpec(ambient=0.1, intensity=1.0)).rgb,
                                      base.rgb)
    lights = [random_light(np.random.default_rng(s), max_lights=3, material_jitter=True) for s in range(30)]
    assert {len(light.extra) for light in lights} == {0, 1, 2}
    assert all(light.roughness is not None and 0.3 <= light.roughness <= 1 for light in lights)
    single = random_light(np.random.default_rng(5))
    assert single.extra == () and single.metallic is None
    assert random_light(np.random.default_rng(5), max_lights=3).direction == single.direction  # same first draws
    with pytest.raises(ValueError, match="extra lights"):
        LightSpec(extra=(second,) * 4)
