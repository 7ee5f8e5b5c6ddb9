"""View templates: the conf group equals the dataclass defaults, templates are cached by content, the
nearest view is the one the camera sees, and template points lie where a render of the pose puts them."""

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import trimesh
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from ssd6d.configs import CONF_DIR
from ssd6d.refine import RefineConfig, TemplateConfig, Templates
from ssd6d.refine.contour import project_model_points
from ssd6d.render.renderer import Renderer

CONF = Path(CONF_DIR) / "refine"
SMALL = TemplateConfig(view_level=1, size=96, contour_points=100, surface_points=100)
K = np.array([[300.0, 0.0, 80.3], [0.0, 300.0, 60.1], [0.0, 0.0, 1.0]])
W, H = 160, 120


def box():
    return trimesh.creation.box(extents=(0.08, 0.05, 0.03))


def test_conf_refine_lists_every_setting_with_the_dataclass_defaults():
    base = OmegaConf.to_container(OmegaConf.load(CONF / "base.yaml"))
    assert base.pop("cache_dir") == "${paths.cache_dir}"  # the one cache folder (tests/test_settings_twins.py)
    assert RefineConfig.from_dict(base) == RefineConfig()  # cache_dir: its default
    assert asdict(RefineConfig.from_dict(base)) == asdict(RefineConfig())
    for mode in ("none", "rgb", "rgbd"):
        assert OmegaConf.load(CONF / f"{mode}.yaml").mode == mode


def test_templates_are_built_once_and_read_back_from_the_cache(tmp_path):
    first = Templates.build({3: box()}, SMALL, tmp_path)
    assert len(list(tmp_path.glob("templates_*.pt"))) == 1
    again = Templates.build({3: box()}, SMALL, tmp_path)
    for name in ("contour", "tips", "surface", "normals"):
        torch.testing.assert_close(getattr(again.objects[3], name), getattr(first.objects[3], name))
    Templates.build({3: trimesh.creation.box(extents=(0.08, 0.05, 0.04))}, SMALL, tmp_path)  # another mesh
    assert len(list(tmp_path.glob("templates_*.pt"))) == 2
    assert first.objects[3].directions.shape == (42, 3)  # the full level-1 icosphere


def test_template_points_fall_on_the_rendered_outline_and_surface():
    """Under a pose between template directions, the nearest template's contour points project onto the
    rendered silhouette's edge (within ~1.5 px) and its surface points onto the rendered depth."""
    templates = Templates.build({3: box()}, TemplateConfig(), cache_dir=None)
    R = torch.from_numpy(Rotation.from_euler("xyz", [25, -40, 70], degrees=True).as_matrix())[None]
    t = torch.tensor([[0.01, -0.005, 0.45]], dtype=torch.float64)
    with Renderer({3: box()}, W, H) as renderer:
        render = renderer.render([3], R.numpy(), t.numpy(), K, rgb=False)
    X, _, valid = templates.contour([3], R, t)
    uv = project_model_points(R, t, X, torch.from_numpy(K))[0][valid[0]].numpy()
    from scipy import ndimage

    mask = render.masks_full[0]
    outline = mask ^ ndimage.binary_erosion(mask)
    distance = ndimage.distance_transform_edt(~outline)
    at = distance[np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1), np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)]
    assert np.median(at) <= 1.0 and np.quantile(at, 0.9) <= 2.0
    points, _, surface_valid = templates.surface([3], R, t)
    p = points[0][surface_valid[0]] @ R[0].T + t[0]
    uv = (p[:, :2] / p[:, 2:] * torch.tensor([300.0, 300.0]) + torch.tensor([80.3, 60.1])).round().long()
    rendered = torch.from_numpy(render.depth)[uv[:, 1].clamp(0, H - 1), uv[:, 0].clamp(0, W - 1)]
    assert ((rendered - p[:, 2]).abs() < 0.002).double().mean() > 0.9  # visible from the camera, on the surface


def test_the_nearest_template_ignores_in_plane_rotation_and_follows_the_viewing_ray():
    templates = Templates.build({3: box()}, SMALL, cache_dir=None).objects[3]
    R = torch.from_numpy(Rotation.random(20, random_state=1).as_matrix())
    on_axis = torch.tensor([[0.0, 0.0, 0.6]], dtype=torch.float64).expand(20, 3)
    spin = torch.from_numpy(Rotation.from_euler("z", np.linspace(-80, 80, 20)[:, None], degrees=True).as_matrix())
    assert (templates.nearest(spin @ R, on_axis) == templates.nearest(R, on_axis)).all()  # same camera position
    camera = -R[:, 2, :]  # seen along the optical axis, the camera lies at -R^T e_z from the object
    chosen = templates.directions.double()[templates.nearest(R, on_axis)]
    assert torch.rad2deg(torch.acos((chosen * camera).sum(-1).clamp(max=1))).max() < 25  # level 1: 42 directions
    # off the axis, the ray matters: the same R seen 30 deg to the side is another direction
    side = torch.tensor([[0.35, 0.0, 0.6]], dtype=torch.float64).expand(20, 3)
    assert (templates.nearest(R, side) != templates.nearest(R, on_axis)).any()
