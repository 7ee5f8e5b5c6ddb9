"""hypothesis_pool and fit_translation_to_box against independent references."""

import inspect

import pytest
import torch
from scipy.spatial.transform import Rotation

from ssd6d.geometry.box_translation import translation_from_box
from ssd6d.geometry.camera import box_from_points, project_points, transform_points
from ssd6d.geometry.rotation import ray_rotation, rotation_from_view_inplane
from ssd6d.geometry.views import inplane_angles, view_sphere
from ssd6d.infer import ReferenceTable, hypothesis_pool
from ssd6d.infer import pool as pool_module
from ssd6d.infer.pool import fit_translation_to_box

K = torch.tensor([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
BOX_POINTS = torch.tensor(
    [[x, y, z] for x in (-0.05, 0.05) for y in (-0.03, 0.03) for z in (-0.02, 0.02)], dtype=torch.float64
)


def test_ray_rotation_comes_from_geometry():
    """One implementation (scipy references in tests/geometry/test_rotation.py), re-exported by infer."""
    import ssd6d.infer

    assert pool_module.ray_rotation is ray_rotation and ssd6d.infer.ray_rotation is ray_rotation
    assert "def ray_rotation" not in inspect.getsource(pool_module)


def pool_inputs(N=4, off_axis=False, box_fit_iterations=0):
    views, inplanes = view_sphere(1), inplane_angles(-10, 10, 5)
    table = ReferenceTable.build(BOX_POINTS, views, inplanes, cache_dir=None)
    g = torch.Generator().manual_seed(0)
    boxes = torch.tensor(
        [[100.0, 120, 180, 190], [300, 200, 340, 260], [10, 10, 90, 60], [500, 400, 600, 470]]
    )[:N]
    view_logits, inplane_logits = (
        torch.randn(N, len(views), generator=g),
        torch.randn(N, len(inplanes), generator=g),
    )
    mask = torch.ones(2, len(views), dtype=torch.bool)
    mask[1, :10] = False
    return (
        {
            "boxes": boxes.double(),
            "K": K.expand(N, 3, 3),
            "labels": torch.tensor([0, 1, 1, 0])[:N],
            "view_logits": view_logits.double(),
            "inplane_logits": inplane_logits.double(),
            "rotations": table.rotations,
            "diag": torch.stack([table.diag] * 2),
            "centre_offset": torch.stack([table.centre_offset] * 2),
            "view_mask": mask,
            "points": torch.stack([table.hull_vertices] * 2),
            "box_fit_iterations": box_fit_iterations,
            "top_views": 3,
            "top_inplanes": 2,
            "off_axis": off_axis,
        },
        views,
        inplanes,
    )


def test_pool_scores_rotations_translations():
    args, views, inplanes = pool_inputs()
    pool = hypothesis_pool(**args)
    assert pool.R.shape == (4, 6, 3, 3) and pool.t.shape == (4, 6, 3) and pool.scores.shape == (4, 6)
    # masked views are never chosen, and the probabilities are renormalised over the kept ones
    assert (pool.view_idx[args["labels"] == 1] >= 10).all()
    for n in range(4):
        logits = args["view_logits"][n].clone()
        if args["labels"][n] == 1:
            logits[:10] = -torch.inf
        pv, pr = logits.softmax(0), args["inplane_logits"][n].softmax(0)
        expected = pv[pool.view_idx[n]] * pr[pool.inplane_idx[n]]
        assert torch.allclose(pool.scores[n], expected)
        assert pool.view_idx[n, 0] == logits.argmax() and pool.inplane_idx[n, 0] == pr.argmax()
    expected_R = rotation_from_view_inplane(
        views.double()[pool.view_idx], inplanes.double()[pool.inplane_idx]
    )
    assert torch.allclose(pool.R, expected_R, atol=1e-6)
    c, v, i = args["labels"][:, None].expand(4, 6), pool.view_idx, pool.inplane_idx
    expected_t = translation_from_box(
        args["boxes"][:, None].expand(4, 6, 4).reshape(-1, 4),
        K,
        args["diag"][c, v, i].reshape(-1),
        args["centre_offset"][c, v, i].reshape(-1, 2),
    )
    assert torch.allclose(pool.t.reshape(-1, 3), expected_t)


def test_off_axis_correction_turns_by_the_ray():
    plain = hypothesis_pool(**pool_inputs()[0])
    corrected = hypothesis_pool(**pool_inputs(off_axis=True)[0])
    assert torch.allclose(corrected.t, plain.t)
    assert torch.allclose(corrected.R, ray_rotation(plain.t) @ plain.R)


def test_off_axis_correction_is_the_default():
    """Networks are trained on ray-relative labels: the pool corrects unless told otherwise."""
    args = pool_inputs(off_axis=True)[0]
    corrected = hypothesis_pool(**args)
    del args["off_axis"]
    default = hypothesis_pool(**args)
    assert torch.equal(default.R, corrected.R) and torch.equal(default.t, corrected.t)
    assert inspect.signature(hypothesis_pool).parameters["off_axis"].default is True


def test_box_fit_reproduces_the_box_of_the_true_pose():
    """Fitted translation of the true rotation: the projected box equals the given one, and t is recovered."""
    R = torch.from_numpy(
        Rotation.from_euler("xyz", [[30, -20, 50], [-60, 10, 170]], degrees=True).as_matrix()
    )
    t = torch.tensor([[0.35, 0.25, 0.9], [-0.2, 0.1, 0.5]], dtype=torch.float64)  # far off-axis
    boxes = box_from_points(project_points(transform_points(R, t, BOX_POINTS), K))
    t0 = t * torch.tensor([1.1, 0.9, 1.15], dtype=torch.float64)
    fitted = fit_translation_to_box(
        boxes, K.expand(2, 3, 3), R, t0, BOX_POINTS.expand(2, 8, 3), iterations=10
    )
    assert torch.allclose(fitted, t, atol=1e-4)


def test_box_fit_reads_a_side_at_the_image_edge_as_cut_there():
    """Objects cut by the image's edge (640 x 480): on one side in x (their box's height is whole), on one side in
    y, and at a corner. From the cut box and the true rotation the fit recovers t where an axis is whole (depth
    from that axis, the cut axis placed by its side inside), and keeps the depth where none is; the same boxes
    read as whole objects give depths several percent off."""
    R = torch.from_numpy(Rotation.from_euler("xyz", [[20, -30, 40], [-50, 10, 100], [10, 60, -20]],
                                             degrees=True).as_matrix())
    t = torch.tensor([[-0.29, 0.02, 0.55], [0.05, 0.22, 0.5], [0.3, -0.23, 0.52]], dtype=torch.float64)
    whole = box_from_points(project_points(transform_points(R, t, BOX_POINTS), K))
    cut = whole.clamp(min=torch.zeros(4, dtype=torch.float64), max=torch.tensor([640.0, 480.0, 640.0, 480.0],
                                                                                   dtype=torch.float64))
    assert cut[0, 0] == 0 and cut[1, 3] == 480 and cut[2, 2] == 640 and cut[2, 1] == 0  # each is cut
    assert (cut != whole).sum(1).tolist() == [1, 1, 2]
    t0 = t * torch.tensor([1.05, 0.95, 1.1], dtype=torch.float64)
    args = (K.expand(3, 3, 3), R, t0, BOX_POINTS.expand(3, 8, 3))
    fitted = fit_translation_to_box(cut, *args, iterations=10, image_size=(640, 480))
    assert torch.allclose(fitted[:2], t[:2], atol=1e-4)
    assert torch.isclose(fitted[2, 2], t0[2, 2])  # a corner: no axis whole, the depth as it was
    naive = fit_translation_to_box(cut, *args, iterations=10)
    assert ((naive[:2, 2] / t[:2, 2] - 1).abs() > 0.03).all(), (naive[:, 2] / t[:, 2]).tolist()
    # boxes inside the image fit as without image_size
    inside = fit_translation_to_box(whole[:0].new_tensor([[100.0, 120, 180, 190]]), K[None], R[:1], t0[:1],
                                    BOX_POINTS[None], iterations=3, image_size=(640, 480))
    plain = fit_translation_to_box(whole[:0].new_tensor([[100.0, 120, 180, 190]]), K[None], R[:1], t0[:1],
                                   BOX_POINTS[None], iterations=3)
    assert torch.equal(inside, plain)


def test_empty_pool_shapes():
    args = pool_inputs()[0]
    for key in ("boxes", "K", "labels", "view_logits", "inplane_logits"):
        args[key] = args[key][:0]
    pool = hypothesis_pool(**args)
    assert pool.R.shape == (0, 6, 3, 3) and pool.t.shape == (0, 6, 3) and pool.scores.shape == (0, 6)


def test_view_mask_without_views_is_rejected():
    args = pool_inputs()[0]
    args["view_mask"][0] = False
    with pytest.raises(ValueError, match="without any view"):
        hypothesis_pool(**args)
