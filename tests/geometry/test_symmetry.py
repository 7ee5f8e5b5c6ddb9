"""Symmetry-aware labels with the real LM-O eggbox (10) and glue (11) symmetries."""

import json
import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from ssd6d.geometry.rotation import geodesic_angle, nearest_view_inplane
from ssd6d.geometry.symmetry import (
    assign_view_inplane,
    canonical_rotation,
    symmetric_view_mask,
    symmetry_rotations,
)
from ssd6d.geometry.views import inplane_angles, view_sphere

VIEWS, INPLANE = view_sphere(3).double(), inplane_angles().double()


def lmo_symmetry(lmo_dir, obj):
    """(BOP symmetries_discrete list, raw 3x3 rotations (K, 3, 3), GT rotations (P, 3, 3)) of an object."""
    info = json.loads((lmo_dir / "models_eval" / "models_info.json").read_text())[str(obj)]
    raw = torch.tensor(info["symmetries_discrete"], dtype=torch.float64).reshape(-1, 4, 4)[:, :3, :3]
    scene_gt = json.loads((lmo_dir / "test" / "000002" / "scene_gt.json").read_text())
    gt = [pose["cam_R_m2c"] for image in scene_gt.values() for pose in image if pose["obj_id"] == obj]
    return info["symmetries_discrete"], raw, torch.tensor(gt, dtype=torch.float64).reshape(-1, 3, 3)


def same_labels(a, b):
    return (a.view_idx == b.view_idx) & (a.inplane_idx == b.inplane_idx)


def test_symmetry_rotations_sets():
    assert torch.equal(symmetry_rotations(), torch.eye(3, dtype=torch.float64)[None])
    continuous = symmetry_rotations(symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    assert continuous.shape == (36, 3, 3) and torch.equal(continuous[0], torch.eye(3, dtype=torch.float64))
    expected = Rotation.from_euler("z", (torch.arange(36).numpy() * 10.0)[:, None], degrees=True).as_matrix()
    assert torch.allclose(continuous, torch.from_numpy(expected), atol=1e-12)
    flip = [1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]  # 180 deg about x
    both = symmetry_rotations([flip], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], continuous_steps=4)
    assert both.shape == (8, 3, 3)
    with pytest.raises(ValueError, match="16 floats"):
        symmetry_rotations([[1, 0, 0]])
    with pytest.raises(ValueError, match="not a rotation"):
        symmetry_rotations([[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]])


def test_an_object_models_arrays_give_the_rotations_of_the_bop_lists():
    """ObjectModel keeps symmetries as (S, 4, 4) arrays and axes as arrays: the same rotations as BOP's lists."""
    import numpy as np

    flip = [1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]
    listed = symmetry_rotations([flip], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], continuous_steps=4)
    arrays = symmetry_rotations(np.array(flip, float).reshape(1, 4, 4),
                                ({"axis": np.array([0.0, 0, 1]), "offset": np.zeros(3)},), continuous_steps=4)
    assert torch.equal(arrays, listed)
    assert torch.equal(symmetry_rotations(np.zeros((0, 4, 4)), ()), torch.eye(3, dtype=torch.float64)[None])


@pytest.mark.parametrize("obj, residual_deg", [(10, 0.19), (11, 1.53)])
def test_bop_symmetry_is_snapped_to_an_exact_half_turn(lmo_dir, obj, residual_deg):
    listed, raw, _ = lmo_symmetry(lmo_dir, obj)
    S = symmetry_rotations(listed)
    assert S.shape == (2, 3, 3)
    # The snapped symmetry is an exact involution; the BOP one is a turn of 180 deg - residual.
    assert geodesic_angle(S[1] @ S[1], torch.eye(3, dtype=torch.float64)).item() < 1e-9
    residual = math.degrees(geodesic_angle(S[1], raw[0]).item())
    assert residual == pytest.approx(residual_deg, abs=0.01)


@pytest.mark.parametrize("obj", [10, 11])
def test_symmetric_poses_get_identical_labels(lmo_dir, obj):
    """R and R @ S share (view, in-plane) for GT and random poses; S the exact (snapped) symmetry."""
    listed, _, gt = lmo_symmetry(lmo_dir, obj)
    S = symmetry_rotations(listed)
    R = torch.cat([gt, torch.from_numpy(Rotation.random(3000, random_state=obj).as_matrix())])
    labels = assign_view_inplane(R, VIEWS, INPLANE, S)
    assert same_labels(labels, assign_view_inplane(R @ S[1], VIEWS, INPLANE, S)).all()
    # Without canonicalisation most symmetric pairs would disagree.
    assert not same_labels(
        nearest_view_inplane(R, VIEWS, INPLANE), nearest_view_inplane(R @ S[1], VIEWS, INPLANE)
    ).any()


@pytest.mark.parametrize("obj, min_agreement", [(10, 0.95), (11, 0.75)])
def test_bop_symmetry_labels_differ_only_by_its_residual(lmo_dir, obj, min_agreement):
    """With the raw BOP matrix, R @ S_bop is R @ S turned by the residual about the symmetry axis: the
    canonical poses stay within that residual, so labels agree except near label boundaries (measured:
    eggbox 97 %, glue 80 % of random poses; eggbox 19/20, glue 18/20 GT poses)."""
    listed, raw, gt = lmo_symmetry(lmo_dir, obj)
    S = symmetry_rotations(listed)
    residual = geodesic_angle(S[1], raw[0])
    R = torch.cat([gt, torch.from_numpy(Rotation.random(3000, random_state=obj).as_matrix())])
    canonical, canonical_bop = canonical_rotation(R, S), canonical_rotation(R @ raw[0], S)
    # Within the residual, either directly or, for views at the canonical half's border, across it.
    direct = geodesic_angle(canonical, canonical_bop)
    across = geodesic_angle(canonical @ S[1], canonical_bop)
    assert torch.minimum(direct, across).max() <= residual + 1e-6
    assert (direct > residual + 1e-6).float().mean() < 0.02
    agree = same_labels(
        assign_view_inplane(R, VIEWS, INPLANE, S), assign_view_inplane(R @ raw[0], VIEWS, INPLANE, S)
    )
    assert agree[len(gt) :].float().mean() >= min_agreement
    assert agree[: len(gt)].float().mean() >= 0.85


@pytest.mark.parametrize(
    "symmetries, kept_range",
    [
        ({"symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}, (169, 220)),
        ({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}, (10, 60)),
        ({"symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]]}, (169, 220)),
    ],
    ids=["half-turn-z", "continuous-z", "half-turn-x"],
)
def test_view_mask_is_consistent_with_canonical_rotation(symmetries, kept_range):
    S = symmetry_rotations(**symmetries)
    mask = symmetric_view_mask(VIEWS, S)
    assert kept_range[0] <= int(mask.sum()) <= kept_range[1]
    R = torch.from_numpy(Rotation.random(5000, random_state=7).as_matrix())
    labels = assign_view_inplane(R, VIEWS, INPLANE, S)
    assert mask[labels.view_idx].all()
    # Canonical poses are symmetric images of the input, and as good as any other candidate's label.
    canonical = canonical_rotation(R, S)
    assert (geodesic_angle(canonical[:, None], R[:, None] @ S[None]).min(dim=1).values < 1e-9).all()


def test_half_turn_about_z_keeps_the_positive_x_half():
    S = symmetry_rotations([[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]])
    R = torch.from_numpy(Rotation.random(2000, random_state=3).as_matrix())
    views = -canonical_rotation(R, S)[:, 2, :]
    assert (views[:, 0] >= -1e-12).all()
