"""Labels the picture can show: the same ray-relative pose rendered on the optical axis and near an image
corner looks the same (up to the camera-turn homography ``K @ R_ray @ K^-1``) and gets the same
(view, in-plane) label, which the old optical-axis rule would not give it; real LM-O ground truth is
labelled ray-relative through ``BopDetectionDataset``."""

import json
import math

import kornia
import numpy as np
import pytest
import torch

from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.data.bop import load_frames, load_models
from ssd6d.data.dataset import BopDetectionDataset, PoseLabeler
from ssd6d.geometry.rotation import (
    geodesic_angle,
    nearest_view_inplane,
    ray_relative_rotation,
    ray_rotation,
    rotation_from_view_inplane,
)
from ssd6d.geometry.symmetry import assign_view_inplane
from ssd6d.geometry.views import ViewConfig
from ssd6d.render.renderer import Renderer

OBJ_ID = 1  # LM-O's ape, no symmetry
DISTANCE = 0.45  # metres: the ape (0.10 m) covers ~130 px
OFF_AXIS_DEG = 27.0


@pytest.fixture(scope="module")
def demo():
    """The shipped LM-O demo models and their Kinect intrinsics (always present)."""
    models = load_models(LMO_DEMO_ROOT, obj_ids=[OBJ_ID])
    camera = json.loads((LMO_DEMO_ROOT / "camera.json").read_text())
    K = np.array([[camera["fx"], 0.0, camera["cx"]], [0.0, camera["fy"], camera["cy"]], [0.0, 0.0, 1.0]])
    return models, {"K": K, "width": camera["width"], "height": camera["height"]}


def corner_ray(K: np.ndarray, width: int, height: int, degrees: float) -> np.ndarray:
    """Unit ray ``degrees`` off the optical axis, towards the bottom-right image corner."""
    corner = np.linalg.solve(K, [width - 1.0, height - 1.0, 1.0])
    towards = corner[:2] / np.linalg.norm(corner[:2]) * math.tan(math.radians(degrees))
    ray = np.array([*towards, 1.0])
    return ray / np.linalg.norm(ray)


def ray_relative_pose() -> torch.Tensor:
    """A ray-relative pose between the grid's views and bins (1.3 deg from a level-3 view's 10 deg bin)."""
    view = torch.tensor([0.35, -0.55, 0.75], dtype=torch.float64)
    return rotation_from_view_inplane(view / view.norm(), torch.tensor(math.radians(11.0), dtype=torch.float64))


def test_same_ray_relative_pose_same_label_and_same_look(demo):
    models, camera = demo
    K, width, height = camera["K"], camera["width"], camera["height"]
    labeler = PoseLabeler(models, ViewConfig(3))
    u = corner_ray(K, width, height, OFF_AXIS_DEG)
    R_rel = ray_relative_pose()
    R_ray = ray_rotation(torch.from_numpy(u))
    assert math.degrees(geodesic_angle(R_ray, torch.eye(3, dtype=torch.float64))) == pytest.approx(OFF_AXIS_DEG)
    R = torch.stack([R_rel, R_ray @ R_rel]).numpy()
    t = np.stack([[0.0, 0.0, DISTANCE], DISTANCE * u])

    # (a) the centre and the corner instance get the same label, the ray-relative pose's own
    views, inplanes = labeler([OBJ_ID, OBJ_ID], R, t)
    assert views[0] == views[1] and inplanes[0] == inplanes[1]
    direct = nearest_view_inplane(R_rel[None], labeler.views, labeler.inplanes)
    assert views[0] == direct.view_idx[0] and inplanes[0] == direct.inplane_idx[0] and direct.in_range[0]

    # (c) the old rule (labels of R itself, relative to the optical axis) tells them apart
    old = nearest_view_inplane(torch.from_numpy(R), labeler.views, labeler.inplanes)
    assert (old.view_idx[0], old.inplane_idx[0]) == (views[0], inplanes[0])
    assert (old.view_idx[1], old.inplane_idx[1]) != (views[1], inplanes[1])

    # (b) turning the camera: the centre render warped by K R_ray K^-1 is the corner render
    with Renderer({OBJ_ID: models[OBJ_ID].mesh}, width, height) as renderer:
        centre = renderer.render([OBJ_ID], R[:1], t[:1], K, rgb=False).masks_full[0]
        corner = renderer.render([OBJ_ID], R[1:], t[1:], K, rgb=False).masks_full[0]
    assert centre.sum() > 5000 and corner.sum() > 5000
    assert not corner[:, : width // 2].any(), "the corner instance must be off-centre"
    K_t = torch.from_numpy(K)
    H = (K_t @ R_ray @ torch.linalg.inv(K_t)).float()
    warped = kornia.geometry.transform.warp_perspective(
        torch.from_numpy(centre).float()[None, None], H[None], (height, width), mode="bilinear"
    )[0, 0].numpy() > 0.5
    iou = (warped & corner).sum() / (warped | corner).sum()
    print(f"\nmask IoU of the warped centre render and the corner render: {iou:.4f} "
          f"({corner.sum()} px, {OFF_AXIS_DEG} deg off axis)")
    assert iou >= 0.97
    # without the warp the masks do not even overlap: the label cannot come from image position
    assert (centre & corner).sum() == 0


def test_real_lmo_instances_are_labelled_ray_relative(lmo_dir):
    models = load_models(lmo_dir)
    labeler = PoseLabeler(models, ViewConfig(3))
    dataset = BopDetectionDataset(lmo_dir, labeler, split="test")
    frames = load_frames(lmo_dir, "test")
    differs, count = 0, 0
    for index in (0, 7, 19):
        sample, frame = dataset[index], frames[index]
        kept = [i for i in frame.instances if i.bbox_visib is not None and i.bbox_visib[2] > i.bbox_visib[0]]
        assert sample["obj_ids"].tolist() == [i.obj_id for i in kept]
        for k, inst in enumerate(kept):
            # direct: BOP's R projected onto SO(3), turned back by its ray, labelled symmetry-aware
            u, _, vt = np.linalg.svd(inst.R)
            R = torch.from_numpy(u @ vt)[None]
            R_rel = ray_relative_rotation(R, torch.from_numpy(inst.t)[None])
            label = assign_view_inplane(R_rel, labeler.views, labeler.inplanes, labeler.sym_rotations[inst.obj_id])
            assert sample["views"][k] == label.view_idx[0] and sample["inplanes"][k] == label.inplane_idx[0]
            old = assign_view_inplane(R, labeler.views, labeler.inplanes, labeler.sym_rotations[inst.obj_id])
            differs += bool(old.view_idx[0] != label.view_idx[0] or old.inplane_idx[0] != label.inplane_idx[0])
            count += 1
    assert count >= 10
    # LM-O's objects sit up to ~35 deg off the axis: most of their on-axis labels are other labels
    assert differs >= count // 2, f"only {differs}/{count} ray-relative labels differ from on-axis ones"
