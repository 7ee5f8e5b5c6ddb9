"""PoseLabeler: ray-relative labels need the translation, and bad input is named."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from ssd6d.data.bop import GtInstance, object_model_from_mesh
from ssd6d.data.dataset import PoseLabeler, make_sample
from ssd6d.geometry.rotation import nearest_view_inplane, ray_relative_rotation, ray_rotation


@pytest.fixture(scope="module")
def labeler():
    return PoseLabeler({4: object_model_from_mesh(4, trimesh.creation.box(extents=(0.08, 0.05, 0.03)))})


def test_labels_are_those_of_the_ray_relative_pose(labeler):
    R = torch.from_numpy(Rotation.random(40, random_state=0).as_matrix())
    rng = np.random.default_rng(1)
    t = torch.from_numpy(np.column_stack([rng.uniform(-0.3, 0.3, (40, 2)), rng.uniform(0.4, 1.2, 40)]))
    views, inplanes = labeler([4] * 40, R.numpy(), t.numpy())
    direct = nearest_view_inplane(ray_relative_rotation(R, t), labeler.views, labeler.inplanes)
    assert torch.equal(views, direct.view_idx) and torch.equal(inplanes, direct.inplane_idx)
    # moving an object along another ray while turning it with the ray keeps its label
    t2 = t * torch.tensor([-1.0, 0.5, 1.0], dtype=torch.float64)
    R2 = ray_rotation(t2) @ ray_relative_rotation(R, t)
    assert all(torch.equal(a, b) for a, b in zip(labeler([4] * 40, R2.numpy(), t2.numpy()), (views, inplanes)))


def test_translation_is_required_and_checked(labeler):
    R = np.eye(3)[None]
    with pytest.raises(TypeError):
        labeler([4], R)  # no silent on-axis labels
    with pytest.raises(ValueError, match="1 rotations but 2 translations"):
        labeler([4], R, np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"front of the camera .*t\[0\]"):
        labeler([4], R, [[0.1, 0.0, -0.5]])
    views, inplanes = labeler([], np.zeros((0, 3, 3)), np.zeros((0, 3)))
    assert views.shape == inplanes.shape == (0,)


def test_make_sample_labels_each_instance_at_its_own_position(labeler):
    R_rel = torch.from_numpy(Rotation.from_euler("xyz", [110, 20, -15], degrees=True).as_matrix())
    t = torch.tensor([[0.0, 0.0, 0.6], [0.25, 0.18, 0.6]], dtype=torch.float64)
    R = ray_rotation(t) @ R_rel
    box = np.array([10.0, 10.0, 50.0, 40.0])
    instances = tuple(GtInstance(obj_id=4, R=R[i].numpy(), t=t[i].numpy(), bbox_obj=box, bbox_visib=box,
                                 visib_fract=1.0) for i in range(2))
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    sample = make_sample(torch.zeros(3, 480, 640), K, instances, labeler, image_size=None)
    assert sample["views"][0] == sample["views"][1] and sample["inplanes"][0] == sample["inplanes"][1]
    on_axis = nearest_view_inplane(R, labeler.views, labeler.inplanes)
    assert (on_axis.view_idx[1], on_axis.inplane_idx[1]) != (sample["views"][1], sample["inplanes"][1])


def test_make_sample_boxes_are_the_whole_objects_clipped_or_the_visible_parts(labeler):
    """A half-hidden instance reaching past the left border: the whole box is bbox_obj clipped to the image,
    the visible one bbox_visib; both scaled with the image, and an instance with nothing visible is left out."""
    eye, t = np.eye(3), np.array([0.0, 0.0, 0.6])
    instances = (
        GtInstance(4, eye, t, bbox_obj=np.array([-20.0, 100.0, 120.0, 200.0]),
                   bbox_visib=np.array([60.0, 100.0, 120.0, 180.0]), visib_fract=0.4),
        GtInstance(4, eye, t, bbox_obj=np.array([300.0, 300.0, 340.0, 330.0]),
                   bbox_visib=np.array([0.0, 0.0, 0.0, 0.0]), visib_fract=0.0),
    )
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    image = torch.zeros(3, 480, 640)
    whole = make_sample(image, K, instances, labeler, image_size=None)
    assert whole["boxes"].tolist() == [[0.0, 100.0, 120.0, 200.0]]
    assert whole["visib_fract"].tolist() == pytest.approx([0.4])
    visible = make_sample(image, K, instances, labeler, image_size=None, box="visible")
    assert visible["boxes"].tolist() == [[60.0, 100.0, 120.0, 180.0]]
    half = make_sample(image, K, instances, labeler, image_size=320)  # 640 x 480 -> 320 x 320
    assert half["boxes"].tolist()[0] == pytest.approx([0.0, 100 * 2 / 3, 60.0, 200 * 2 / 3])
    with pytest.raises(ValueError, match="box must be one of"):
        make_sample(image, K, instances, labeler, image_size=None, box="amodal")
