"""Synthetic scenes (ssd6d.data.synthetic_scenes) and the datasets written from them (ssd6d.data.synthetic_dataset):
labels, determinism, BOP round trip, resume after a kill, and GL-safe workers."""

import json
import multiprocessing
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from torch.utils.data import DataLoader

from ssd6d.data.backgrounds import BackgroundPool
from ssd6d.data.bop import load_frames, load_models, object_model_from_mesh
from ssd6d.data.cutouts import HELD_OUT_EVERY
from ssd6d.data.dataset import BopDetectionDataset, PoseLabeler, SyntheticSceneDataset, collate_detection
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.data.synthetic_scenes import (
    SceneConfig,
    SceneGenerator,
    sample_poses,
    scaled_kinect_K,
    smoothly_warped,
)
from ssd6d.geometry.camera import box_from_points, project_points
from ssd6d.geometry.rotation import geodesic_angle, nearest_view_inplane, ray_relative_rotation
from ssd6d.geometry.views import ViewConfig

CONFIG = SceneConfig(width=96, height=72, min_objects=2, max_objects=3, distance_range=(0.3, 0.6),
                     min_visib_fract=0.3, min_visib_pixels=10)


def coloured(mesh: trimesh.Trimesh, rgb) -> trimesh.Trimesh:
    mesh.visual.vertex_colors = np.tile([*rgb, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    return mesh


def toy_models():
    """Two small objects in metres: a box (no symmetry) and a cylinder (continuous symmetry about z)."""
    box = coloured(trimesh.creation.box(extents=(0.08, 0.05, 0.03)), (200, 40, 40))
    cylinder = coloured(trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24), (40, 200, 40))
    return {
        1: object_model_from_mesh(1, box),
        2: object_model_from_mesh(
            2, cylinder, symmetries_continuous=({"axis": np.array([0.0, 0, 1]), "offset": np.zeros(3)},)
        ),
    }


@pytest.fixture(scope="module")
def generator():
    return SceneGenerator(toy_models(), CONFIG)


def test_scene_ground_truth_matches_projection_and_config(generator):
    checked = 0
    for index in range(6):
        scene = generator.generate(seed=3, index=index)
        assert scene.rgb.shape == (72, 96, 3) and scene.rgb.dtype == np.uint8
        assert 1 <= len(scene.instances) <= CONFIG.max_objects
        for inst in scene.instances:
            assert CONFIG.distance_range[0] <= inst.t[2] <= CONFIG.distance_range[1]
            assert inst.visib_fract >= CONFIG.min_visib_fract
            np.testing.assert_allclose(inst.R @ inst.R.T, np.eye(3), atol=1e-9)
            # The full mask's box is the projected mesh's box (1 px of rasterisation), when inside the image.
            X = torch.from_numpy(generator.models[inst.obj_id].mesh.vertices @ inst.R.T + inst.t)
            box = box_from_points(project_points(X[None], torch.from_numpy(scene.K)[None]))[0].numpy()
            if (box[:2] >= 0).all() and box[2] <= 96 and box[3] <= 72:
                np.testing.assert_allclose(inst.bbox_obj, box, atol=1.5)
                checked += 1
            vx1, vy1, vx2, vy2 = inst.bbox_visib
            assert inst.bbox_obj[0] <= vx1 < vx2 <= inst.bbox_obj[2]
            assert inst.bbox_obj[1] <= vy1 < vy2 <= inst.bbox_obj[3]
    assert checked >= 3


def test_sampled_ray_relative_inplane_angles_stay_in_the_binned_range():
    """The ray-relative pose R_ray(t)^T R (what the picture shows) has an in-range label at its view level;
    the optical-axis one does not always (off-axis objects are turned by up to ~30 deg)."""
    for level in (1, 3):
        R, t = sample_poses(np.random.default_rng(level), 1000, SceneConfig(views=ViewConfig(level)),
                            scaled_kinect_K(640, 480))
        labeler = PoseLabeler(toy_models(), ViewConfig(level))
        R_rel = ray_relative_rotation(torch.from_numpy(R), torch.from_numpy(t))
        label = nearest_view_inplane(R_rel, labeler.views, labeler.inplanes)
        assert label.in_range.all()
        assert (label.angular_error < np.radians(25 if level == 1 else 8)).all()
        assert (t[:, 2] >= 0.35).all() and (t[:, 2] <= 1.5).all()
        # Ray-relative views cover the whole hemisphere: every octant of the upper half is sampled.
        views = -R_rel[:, 2, :].numpy()  # camera z row is minus the view
        assert (views[:, 2] >= -1e-9).all()
        assert len({(x > 0, y > 0) for x, y in views[:, :2]}) == 4
        # The poses themselves are turned by the ray: the on-axis labels are no longer all in range.
        on_axis = nearest_view_inplane(torch.from_numpy(R), labeler.views, labeler.inplanes)
        assert not on_axis.in_range.all()
        off_axis_deg = np.degrees(np.arccos(t[:, 2] / np.linalg.norm(t, axis=1)))
        np.testing.assert_allclose(
            np.degrees(geodesic_angle(torch.from_numpy(R), R_rel).numpy()), off_axis_deg, atol=1e-6
        )


def test_generated_instances_have_in_range_ray_relative_labels(generator):
    """Rendered scenes keep the sampler's guarantee: each kept instance's ray-relative label is in range."""
    views, bins = CONFIG.views.views().double(), CONFIG.views.inplanes().double()
    count = 0
    for index in range(4):
        scene = generator.generate(seed=5, index=index)
        R = torch.from_numpy(np.array([i.R for i in scene.instances]).reshape(-1, 3, 3))
        t = torch.from_numpy(np.array([i.t for i in scene.instances]).reshape(-1, 3))
        assert nearest_view_inplane(ray_relative_rotation(R, t), views, bins).in_range.all()
        count += len(R)
    assert count >= 4


def test_same_seed_same_scene_other_index_other_scene(generator):
    a, b = generator.generate(7, 2), SceneGenerator(toy_models(), CONFIG).generate(7, 2)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert [i.obj_id for i in a.instances] == [i.obj_id for i in b.instances]
    for x, y in zip(a.instances, b.instances):
        np.testing.assert_array_equal(x.R, y.R)
        np.testing.assert_array_equal(x.t, y.t)
    assert not np.array_equal(a.rgb, generator.generate(7, 3).rgb)


def test_written_dataset_reads_back_exactly(generator, tmp_path):
    root = write_synthetic_dataset(tmp_path / "ds", generator, num_images=5, seed=1, progress=False)
    frames = load_frames(root, "train")
    assert [f.im_id for f in frames] == list(range(5))
    labeler = PoseLabeler(load_models(root), ViewConfig(2))
    dataset = BopDetectionDataset(root, labeler, split="train")
    for frame, sample in zip(frames, dataset):
        scene = generator.generate(1, frame.im_id)
        assert len(frame.instances) == len(scene.instances)
        np.testing.assert_allclose(frame.K, scene.K, rtol=1e-12)
        for got, want in zip(frame.instances, scene.instances):
            assert got.obj_id == want.obj_id
            np.testing.assert_allclose(got.R, want.R, atol=1e-12)
            np.testing.assert_allclose(got.t, want.t, atol=1e-12)
            np.testing.assert_array_equal(got.bbox_obj, want.bbox_obj)
            np.testing.assert_array_equal(got.bbox_visib, want.bbox_visib)
            assert got.visib_fract == pytest.approx(want.visib_fract)
        np.testing.assert_array_equal((frame.read_rgb() * 255).round().byte().permute(1, 2, 0).numpy(), scene.rgb)
        views, inplanes = labeler([i.obj_id for i in scene.instances], np.array([i.R for i in scene.instances]),
                                  np.array([i.t for i in scene.instances]))
        assert torch.equal(sample["views"], views) and torch.equal(sample["inplanes"], inplanes)


def test_rerun_with_other_arguments_is_refused(generator, tmp_path):
    write_synthetic_dataset(tmp_path, generator, num_images=1, seed=0, progress=False)
    with pytest.raises(ValueError, match="seed: 0 there, 5 now"):
        write_synthetic_dataset(tmp_path, generator, num_images=1, seed=5, progress=False)


def test_a_dataset_written_before_a_setting_existed_resumes_at_its_default(tmp_path):
    """A manifest without a scene setting added since (here the cut-outs') was made with its default: a resume
    at the default goes on, one at another value is refused."""
    write_synthetic_dataset(tmp_path, SceneGenerator(toy_models(), CONFIG), num_images=1, progress=False)
    manifest = json.loads((tmp_path / "ssd6d_synth.json").read_text())
    for key in ("cutout_dir", "max_cutouts", "cutout_size", "cutout_split"):
        del manifest["scene_config"][key]
    (tmp_path / "ssd6d_synth.json").write_text(json.dumps(manifest))
    write_synthetic_dataset(tmp_path, SceneGenerator(toy_models(), CONFIG), num_images=1, progress=False)
    assert len(load_frames(tmp_path, "train")) == 1
    other = SceneConfig(**{**CONFIG.__dict__, "cutout_dir": str(tmp_path), "max_cutouts": 1})
    with pytest.raises(ValueError, match=re.escape("scene_config.max_cutouts: 0 there, 1 now")):
        write_synthetic_dataset(tmp_path, SceneGenerator(toy_models(), other), num_images=1, progress=False)


def photo_folder(folder: Path) -> Path:
    folder.mkdir()
    Image.fromarray(np.full((64, 64, 3), 128, np.uint8)).save(folder / "grey.png")
    return folder


@pytest.mark.parametrize("change", ["with_depth", "backgrounds", "mesh", "scene_config"])
def test_resume_with_anything_that_shapes_the_files_changed_is_refused(tmp_path, change):
    """Every argument the written images depend on is in the manifest: a resumed run with another one would
    leave a folder that mixes both (e.g. depth for some frames only)."""
    models, config, backgrounds, with_depth = toy_models(), CONFIG, None, True
    write_synthetic_dataset(tmp_path / "out", SceneGenerator(models, config), 1, progress=False)
    if change == "with_depth":
        with_depth, expected = False, "with_depth: True there, False now"
    elif change == "backgrounds":
        backgrounds, expected = BackgroundPool(photo_folder(tmp_path / "photos")), "backgrounds.source: scikit-image there"
    elif change == "mesh":
        models[2] = object_model_from_mesh(2, coloured(trimesh.creation.box(extents=(0.05, 0.05, 0.05)), (9, 9, 9)))
        expected = "models.2: "
    else:
        config, expected = SceneConfig(**{**CONFIG.__dict__, "max_objects": 2}), "scene_config.max_objects: 3 there, 2 now"
    with pytest.raises(ValueError, match=re.escape(expected)):
        write_synthetic_dataset(tmp_path / "out", SceneGenerator(models, config, backgrounds), 2, progress=False,
                                with_depth=with_depth)
    assert len(load_frames(tmp_path / "out", "train")) == 1  # nothing was added


@pytest.mark.parametrize("arguments", [{"num_images": -5}, {"num_images": 0}, {"images_per_scene": 0}])
def test_non_positive_counts_are_errors_not_empty_datasets(generator, tmp_path, arguments):
    with pytest.raises(ValueError, match="need num_images >= 1, images_per_scene >= 1"):
        write_synthetic_dataset(tmp_path, generator, **{"num_images": 1, **arguments}, progress=False)
    assert not any(tmp_path.iterdir())


def test_images_too_small_for_any_object_are_an_error():
    with pytest.raises(ValueError, match=r"scenes of 8 x 6 pixels cannot show any object: .* covers at most \d+ pixels .* min_visib_pixels=50"):
        SceneGenerator(toy_models(), SceneConfig(width=8, height=6, min_visib_pixels=50))
    with pytest.raises(ValueError, match="cannot show any object"):  # large enough images, objects too far away
        SceneGenerator(toy_models(), SceneConfig(width=64, height=48, distance_range=(3.0, 4.0), min_visib_pixels=10))
    SceneGenerator(toy_models(), SceneConfig(width=64, height=48, distance_range=(0.3, 0.4), min_visib_pixels=10))


RESUME_SCRIPT = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from data.test_synthetic_scenes import CONFIG, toy_models
    from ssd6d.data.synthetic_dataset import write_synthetic_dataset
    from ssd6d.data.synthetic_scenes import SceneGenerator
    write_synthetic_dataset({root!r}, SceneGenerator(toy_models(), CONFIG), num_images=12, seed=4,
                            flush_every=2, progress=False)
    """
)


def _scene_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_killed_run_resumes_without_duplicates_or_corruption(generator, tmp_path):
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    script = RESUME_SCRIPT.format(tests=str(Path(__file__).parents[1]), root=str(killed))
    proc = subprocess.Popen([sys.executable, "-c", script])
    gt = killed / "train" / "000000" / "scene_gt.json"
    deadline = time.time() + 120
    while time.time() < deadline and not (gt.is_file() and len(json.loads(gt.read_text())) >= 4):
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    written = len(json.loads(gt.read_text()))
    assert 4 <= written < 12, "the run was not killed half-way"

    write_synthetic_dataset(killed, SceneGenerator(toy_models(), CONFIG), num_images=12, seed=4, progress=False)
    write_synthetic_dataset(clean, generator, num_images=12, seed=4, progress=False)
    assert _scene_files(killed) == _scene_files(clean)


def _labels(batch):
    return [(t["obj_ids"].tolist(), t["views"].tolist(), t["inplanes"].tolist()) for t in batch[1]]


# spawn-started workers import the package anew (slow); forked ones are where a parent's context is a trap
@pytest.mark.parametrize("context", ["fork", pytest.param("spawn", marks=pytest.mark.slow)])
def test_dataloader_workers_render_after_parent_made_a_gl_context(context):
    generator = SceneGenerator(toy_models(), CONFIG)
    generator.generate(0, 0)  # the parent now holds an EGL context: the trap for forked workers
    dataset = SyntheticSceneDataset(generator, PoseLabeler(generator.models, ViewConfig(1)), length=4, seed=9)
    loader = DataLoader(dataset, batch_size=2, num_workers=2, collate_fn=collate_detection,
                        multiprocessing_context=multiprocessing.get_context(context), timeout=120)
    in_workers = list(loader)
    in_parent = [collate_detection([dataset[0], dataset[1]]), collate_detection([dataset[2], dataset[3]])]
    for got, want in zip(in_workers, in_parent):
        assert torch.equal(got[0], want[0])
        assert _labels(got) == _labels(want)


@pytest.mark.slow  # two spawn-started render processes
def test_parallel_writer_matches_serial(generator, tmp_path):
    generator.generate(0, 0)  # a parent context exists here too
    write_synthetic_dataset(tmp_path / "par", generator, num_images=4, seed=2, workers=2, progress=False)
    write_synthetic_dataset(tmp_path / "ser", generator, num_images=4, seed=2, workers=0, progress=False)
    par, ser = _scene_files(tmp_path / "par"), _scene_files(tmp_path / "ser")
    assert par.keys() == ser.keys()
    assert all(par[k] == ser[k] for k in par if not k.endswith(".ply"))


CLUTTER = SceneConfig(**{**CONFIG.__dict__, "max_distractors": 3, "distractor_size": (0.03, 0.06)})


def test_distractors_hide_objects_are_unlabelled_and_leave_clean_streams_alone(generator):
    """Rendered surface outside every object's box is clutter; some objects lose pixels to it."""
    cluttered = SceneGenerator(toy_models(), CLUTTER)
    unexplained, hidden = 0, 0
    for index in range(12):
        scene = cluttered.generate(3, index)
        assert all(inst.obj_id in (1, 2) for inst in scene.instances)  # clutter is never labelled
        labelled = np.zeros(scene.depth.shape, bool)
        for inst in scene.instances:
            x0, y0, x1, y1 = inst.bbox_obj.astype(int)
            labelled[y0:y1, x0:x1] = True
        unexplained += int(((scene.depth > 0) & ~labelled).sum())  # rendered surface outside every object box
        hidden += sum(inst.visib_fract < 0.99 for inst in scene.instances)
    assert unexplained > 0 and hidden > 0
    # without distractors the stream is the one it always was
    again = SceneGenerator(toy_models(), CONFIG).generate(3, 5)
    np.testing.assert_array_equal(again.rgb, generator.generate(3, 5).rgb)


def test_photometric_scenes_are_jittered_deterministically(generator):
    jittered = SceneGenerator(toy_models(), SceneConfig(**{**CONFIG.__dict__, "photometric": True}))
    a, b, plain = jittered.generate(4, 1), jittered.generate(4, 1), generator.generate(4, 1)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert np.abs(a.rgb.astype(int) - plain.rgb).mean() > 1.0
    np.testing.assert_array_equal(a.depth, plain.depth)  # the geometry and labels are untouched
    assert [i.obj_id for i in a.instances] == [i.obj_id for i in plain.instances]
    torch.manual_seed(7)
    before = torch.rand(3)
    torch.manual_seed(7)
    jittered.generate(4, 2)
    torch.testing.assert_close(torch.rand(3), before)  # torch's global generator is left as it was


def test_smooth_warp_moves_pixels_by_its_sigma_and_keeps_neighbours_together():
    rows, cols = np.mgrid[:240, :320].astype(np.float64)
    ramps = np.stack([rows, cols], axis=-1)  # each pixel holds its own position: the warp is value - position
    moved = (smoothly_warped(np.random.default_rng(0), ramps, 2.0, 32.0) - ramps)[16:-16, 16:-16]  # away from clamping
    np.testing.assert_allclose(moved.reshape(-1, 2).std(0), 2.0, rtol=0.15)
    assert np.abs(moved.reshape(-1, 2).mean(0)).max() < 0.6
    neighbours = np.corrcoef(moved[:, :-4, 1].ravel(), moved[:, 4:, 1].ravel())[0, 1]
    far = np.corrcoef(moved[:, :-96, 1].ravel(), moved[:, 96:, 1].ravel())[0, 1]
    assert neighbours > 0.9 and abs(far) < 0.3  # smooth over a few pixels, independent across an object


def test_outline_noise_warps_only_the_image(generator):
    noisy = SceneGenerator(toy_models(), SceneConfig(**{**CONFIG.__dict__, "outline_noise": 1.5,
                                                         "outline_noise_scale": 8.0}))
    a, b, plain = noisy.generate(4, 1), noisy.generate(4, 1), generator.generate(4, 1)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert np.abs(a.rgb.astype(int) - plain.rgb).mean() > 0.5
    np.testing.assert_array_equal(a.depth, plain.depth)  # the geometry and labels are the unwarped render's
    assert [(i.obj_id, i.bbox_obj.tolist()) for i in a.instances] == [(i.obj_id, i.bbox_obj.tolist())
                                                                        for i in plain.instances]
    with pytest.raises(ValueError, match="outline_noise"):
        SceneConfig(outline_noise=-1.0)


def test_distractor_settings_are_checked():
    with pytest.raises(ValueError, match="max_distractors"):
        SceneConfig(max_distractors=-1)
    with pytest.raises(ValueError, match="distractor_size"):
        SceneConfig(distractor_size=(0.1, 0.05))


def test_clustered_scenes_gather_their_objects_and_leave_the_stream_alone_when_off():
    """cluster_p = 1: a scene's objects project about one point, each off it by a normal of cluster_spread of
    the image's side per axis; cluster_p = 0 draws what the stream drew before the option existed."""
    K = scaled_kinect_K(640, 480)

    def pixels(config, seed):
        _, t = sample_poses(np.random.default_rng(seed), 6, config, K, cluster=True)
        uv = (t @ K.T)[:, :2] / t[:, 2:]
        return uv / [640, 480]

    spread = 0.05
    gathered = np.stack([pixels(SceneConfig(cluster_p=1.0, cluster_spread=spread), s) for s in range(200)])
    offsets = gathered - gathered.mean(1, keepdims=True)
    assert offsets.std() == pytest.approx(spread * np.sqrt(5 / 6), rel=0.1)  # about the sample mean of 6
    plain = np.stack([pixels(SceneConfig(), s) for s in range(200)])
    assert (plain - plain.mean(1, keepdims=True)).std() > 0.2  # uniform over the image
    R0, t0 = sample_poses(np.random.default_rng(3), 6, SceneConfig(), K)
    R1, t1 = sample_poses(np.random.default_rng(3), 6, SceneConfig(cluster_p=0.0), K, cluster=True)
    assert np.array_equal(R0, R1) and np.array_equal(t0, t1)
    with pytest.raises(ValueError, match="cluster_p must be in"):
        SceneConfig(cluster_p=1.5)


def test_cutouts_are_pasted_behind_the_objects_and_leave_the_scene_as_drawn(tmp_path):
    """Cut-outs change only background pixels, by their premultiplied colour, and from a stream of their own."""
    picture = np.zeros((40, 40, 4), np.uint8)
    picture[8:32, 8:32] = (250, 0, 250, 255)  # magenta, which the toy objects and black backgrounds never show
    (tmp_path / "cutouts").mkdir()
    for i in range(HELD_OUT_EVERY + 1):  # the first is held out
        Image.fromarray(picture).save(tmp_path / "cutouts" / f"p{i:02d}.png")
    (tmp_path / "black").mkdir()
    Image.fromarray(np.zeros((72, 96, 3), np.uint8)).save(tmp_path / "black" / "black.png")
    black = BackgroundPool(tmp_path / "black")
    plain = SceneGenerator(toy_models(), CONFIG, black)
    pasted = SceneGenerator(toy_models(), SceneConfig(**{**CONFIG.__dict__, "cutout_dir": str(tmp_path / "cutouts"),
                                                         "max_cutouts": 6, "cutout_size": (10, 30)}), black)
    magenta = 0
    for index in range(6):
        a, b = pasted.generate(5, index), plain.generate(5, index)
        np.testing.assert_array_equal(a.depth, b.depth)
        assert [(i.obj_id, i.bbox_obj.tolist()) for i in a.instances] == [(i.obj_id, i.bbox_obj.tolist())
                                                                            for i in b.instances]
        objects = a.depth > 0
        np.testing.assert_array_equal(a.rgb[objects], b.rgb[objects])  # behind the objects: never over them
        assert (b.rgb[~objects] == 0).all()
        changed = (a.rgb[~objects] != 0).any(-1)
        tone = a.rgb[~objects][changed].astype(int)
        assert (np.abs(tone[:, 0] - tone[:, 2]) <= 2).all() and (tone[:, 1] <= 2).all()  # premultiplied magenta
        magenta += int(changed.sum())
    assert magenta > 200
    with pytest.raises(ValueError, match="max_cutouts"):
        SceneConfig(max_cutouts=2)  # no folder
    with pytest.raises(ValueError, match="cutout_split"):
        SceneConfig(cutout_split="test")
