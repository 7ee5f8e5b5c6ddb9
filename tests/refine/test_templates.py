"""View templates: the conf group equals the dataclass defaults, templates are cached by content, the
nearest view is the one the camera sees, and template points lie where a render of the pose puts them."""

from dataclasses import asdict, replace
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
WITH_INTERIOR = replace(SMALL, interior_points=100)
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


def test_fill_holes_leaves_the_rims_of_small_holes_out_of_the_contour(tmp_path):
    """A ring seen along its axis (from the +z template direction) shows the background through its hole: the
    contour has points on the inner rim, unless ``fill_holes`` exceeds the hole's share of the silhouette (its
    area over the disc's, 0.25 here)."""
    ring = trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.02)
    on_axis = torch.tensor([0.0, 0.0, 1.0])

    def inner_rim_share(fill_holes):
        templates = Templates.build({3: ring}, replace(SMALL, fill_holes=fill_holes), tmp_path).objects[3]
        view = int((templates.directions @ on_axis).argmax())
        radius = templates.contour[view][templates.contour_valid[view]][:, :2].norm(dim=-1)
        return float((radius < 0.03).double().mean())

    assert inner_rim_share(0.0) > 0.2  # the rims' lengths are 1 : 2
    assert inner_rim_share(0.2) > 0.2  # the hole is larger than that share
    assert inner_rim_share(0.3) == 0.0
    assert len(list(tmp_path.glob("templates_*.pt"))) == 3  # the setting is part of the cache key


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


def two_coloured_box(split: float = 0.0175) -> trimesh.Trimesh:
    """The box, subdivided, dark where model x < split and light beyond: a colour edge across its faces."""
    mesh = box().subdivide().subdivide().subdivide().subdivide()
    light = mesh.vertices[:, 0] > split
    colours = np.where(light[:, None], [230, 230, 230, 255], [40, 40, 160, 255]).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colours)
    return mesh


def test_interior_points_lie_on_the_colour_edge_with_normals_across_it():
    """Seen face-on, the box's only edge inside its outline is where its colour changes (model x = 0.0175):
    the interior points lie on it, and their 2D normals point along the image's x, across it."""
    mesh = two_coloured_box()
    templates = Templates.build({3: mesh}, WITH_INTERIOR, cache_dir=None)
    R = torch.from_numpy(Rotation.from_euler("xyz", [4, -3, 0], degrees=True).as_matrix())[None]
    t = torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64)
    X, tips, valid = templates.interior([3], R, t)
    X, tips = X[0][valid[0]], tips[0][valid[0]]
    assert len(X) >= 10
    assert ((X[:, 0] - 0.0175).abs() < 0.004).double().mean() > 0.9
    uv, tip_uv = (project_model_points(R, t, p[None], torch.from_numpy(K))[0] for p in (X, tips))
    normals = torch.nn.functional.normalize(tip_uv - uv, dim=-1)
    assert (normals[:, 0].abs() > 0.9).double().mean() > 0.9
    plain = Templates.build({3: box()}, WITH_INTERIOR, cache_dir=None)
    assert plain.interior([3], R, t)[2].sum() <= 0.2 * len(X)  # one colour: (nearly) no interior edges
    none_asked = Templates.build({3: mesh}, SMALL, cache_dir=None)
    assert none_asked.interior([3], R, t)[0].shape == (1, 0, 3)


def test_interior_points_of_the_albedo_are_the_colour_edges_alone():
    """Lit by ambient light alone, a one-coloured box has no interior edge in any view (its creases show only
    when shaded); the two-coloured box keeps its colour edge."""
    albedo = replace(WITH_INTERIOR, interior_albedo=True)
    shaded_plain = Templates.build({3: box()}, WITH_INTERIOR, cache_dir=None).objects[3]
    assert shaded_plain.interior_valid.any(1).sum() >= 10  # creases, seen obliquely
    assert not Templates.build({3: box()}, albedo, cache_dir=None).objects[3].interior_valid.any()
    R = torch.from_numpy(Rotation.from_euler("xyz", [4, -3, 0], degrees=True).as_matrix())[None]
    coloured = Templates.build({3: two_coloured_box()}, albedo, cache_dir=None)
    X, _, valid = coloured.interior([3], R, torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64))
    assert valid.sum() >= 10 and ((X[0][valid[0]][:, 0] - 0.0175).abs() < 0.004).all()
