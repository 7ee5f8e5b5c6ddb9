"""End-to-end oracle tests of the decoding path: network outputs built from ground truth (``oracle_outputs``)
must give back every instance, with its best pose within the sampling resolution in rotation and a few
percent of the distance in translation. Poses come from ssd6d.data.synthetic_scenes's sampler (synthetic scenes,
no pixels needed) and from the real LM-O frames' ground truth.

Training labels are ray-relative (``ssd6d.data.dataset.PoseLabeler``) and the decoder's default corrects
for the ray (``off_axis=True``); the optical-axis pairing (``off_axis=False``, old checkpoints) is kept as a
reference: the ray-relative labels must recover poses as well as the on-axis ones did.

Run with ``-s`` to see the measured errors (median / 95th percentile), for both off-axis settings.
"""

import math

import numpy as np
import pytest
import torch
import trimesh
from torchvision.ops import box_iou

from ssd6d.data.bop import load_models, load_scene
from ssd6d.data.synthetic_scenes import SceneConfig, sample_poses, scaled_kinect_K
from ssd6d.data.targets import match_default_boxes
from ssd6d.eval.pose import add, adds
from ssd6d.geometry.camera import box_from_points, project_points, transform_points
from ssd6d.geometry.rotation import geodesic_angle, ray_relative_rotation
from ssd6d.geometry.symmetry import assign_view_inplane, symmetry_rotations
from ssd6d.geometry.views import EQUATOR_TOLERANCE, LEVEL3_COVERING_RADIUS, inplane_angles, view_sphere
from ssd6d.infer import DecoderConfig, OutputDecoder
from ssd6d.infer.oracle import oracle_outputs
from ssd6d.infer.pool import BORDER_MARGIN
from ssd6d.model.priors import DEFAULT_ASPECT_RATIOS, default_boxes, linear_scales

S = 299
# InceptionV4's six maps at 299 x 299 (the paper's network), see ssd6d.model.backbone.
PRIORS = default_boxes([71, 35, 17, 9, 5, 3], S, linear_scales(6), DEFAULT_ASPECT_RATIOS)
INPLANE_STEP = math.radians(5.0)
WIDTH, HEIGHT = 640, 480


def covering_radius(level: int) -> float:
    """Largest angle (radians) from a direction to its nearest icosphere vertex, from trimesh's icosphere:
    the largest circumradius of its triangles (their circumcentres are the Voronoi vertices)."""
    sphere = trimesh.creation.icosphere(subdivisions=level)
    corners = sphere.vertices[sphere.faces]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    cos = np.abs((normal * corners[:, 0]).sum(1))
    return float(np.arccos(cos.min()))


def test_covering_radius_reference_matches_level3_constant():
    assert covering_radius(3) == pytest.approx(LEVEL3_COVERING_RADIUS, abs=math.radians(0.01))


def object_symmetries(model):
    """BOP symmetry transforms with the identity first: rotations (S, 3, 3), translations (S, 3) metres."""
    T = np.concatenate([np.eye(4)[None], model.symmetries_discrete])
    return torch.from_numpy(T[:, :3, :3]), torch.from_numpy(T[:, :3, 3])


def pose_labels(obj_ids, R, t, models, views, inplanes, relative_to_ray):
    """Symmetry-canonical (view, in-plane) labels of GT poses (M,), relative to the optical axis (as old
    checkpoints were trained) or to the ray through the object origin (as ``PoseLabeler`` labels them).
    ``coverable`` (M,) is False where the sampling bound does not apply: the in-plane angle is outside the
    bins or the view is below the views' hemisphere (LM-O's and on-axis views of off-axis objects can be)."""
    if relative_to_ray:
        R = ray_relative_rotation(R, t)
    below = (
        -R[:, 2, 2] < -EQUATOR_TOLERANCE
        if views[:, 2].min() >= -EQUATOR_TOLERANCE
        else torch.zeros(len(R), dtype=bool)
    )
    view_idx = torch.empty(len(R), dtype=torch.long)
    inplane_idx, in_range = view_idx.clone(), torch.empty(len(R), dtype=torch.bool)
    for obj_id in set(obj_ids.tolist()):
        mine = obj_ids == obj_id
        sym = models[obj_id].symmetries_discrete
        sym_rotations = symmetry_rotations(sym.reshape(-1, 16).tolist() or None)
        label = assign_view_inplane(R[mine], views.double(), inplanes.double(), sym_rotations)
        view_idx[mine], inplane_idx[mine], in_range[mine] = label.view_idx, label.inplane_idx, label.in_range
    return view_idx, inplane_idx, in_range & ~below


def pose_errors(models, obj_ids, R_est, t_est, R_gt, t_gt):
    """Rotation error (deg) and translation error (m) to the closest symmetric equivalent of the GT pose."""
    rot, trans = [], []
    for obj_id, Re, te, Rg, tg in zip(obj_ids.tolist(), R_est, t_est, R_gt, t_gt):
        sym_R, sym_t = object_symmetries(models[obj_id])
        angles = geodesic_angle(Re[None], Rg[None] @ sym_R)
        k = angles.argmin()
        rot.append(math.degrees(angles[k]))
        trans.append((te - (Rg @ sym_t[k] + tg)).norm().item())
    return torch.tensor(rot), torch.tensor(trans)


def synthetic_instances(models, num_images, seed):
    """Per image: distinct object ids (M,), R (M, 3, 3), t (M, 3), tight projected boxes (M, 4), from
    ssd6d.data.synthetic_scenes's pose sampler with its default scene configuration at 640 x 480 (ray-relative poses
    in range at level 3, turned onto their rays)."""
    config = SceneConfig(width=WIDTH, height=HEIGHT)
    K = scaled_kinect_K(WIDTH, HEIGHT)
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(num_images):
        n = int(rng.integers(1, min(4, len(models)) + 1))
        obj_ids = rng.choice(sorted(models), size=n, replace=False)
        R, t = (torch.from_numpy(a) for a in sample_poses(rng, n, config, K))
        images.append((torch.from_numpy(obj_ids), R, t, projected_boxes(models, obj_ids, R, t, K)))
    return torch.from_numpy(K), images


def projected_boxes(models, obj_ids, R, t, K):
    """The meshes' projected boxes cut to the image, as training labels them (``ssd6d.data.compose`` takes boxes of
    masks on the canvas): the decoder reads a side at the image's edge as cut there (``fit_translation_to_box``)."""
    boxes = []
    for obj_id, Ri, ti in zip(obj_ids.tolist(), R, t):
        points = transform_points(Ri[None], ti[None], torch.from_numpy(models[obj_id].mesh.vertices))
        boxes.append(box_from_points(project_points(points, torch.from_numpy(K))))
    image = torch.tensor([WIDTH, HEIGHT, WIDTH, HEIGHT], dtype=torch.float64)
    return torch.minimum(torch.cat(boxes).clamp(min=0.0), image)


def run_oracle(decoder, models, K, images, relative_to_ray):
    """Decode oracle outputs of every image; return per GT instance: found, rotation/translation errors of
    the best hypothesis, the smallest rotation error in its pool, in_range of its label, and the poses."""
    views, inplanes = decoder.views, decoder.inplanes
    class_of = {obj_id: c for c, obj_id in enumerate(decoder.obj_ids.tolist())}
    scale = torch.tensor([S / WIDTH, S / HEIGHT] * 2, dtype=torch.float64)
    ground_truth, labels_in_range = [], []
    for obj_ids, R, t, boxes in images:
        view_idx, inplane_idx, in_range = pose_labels(obj_ids, R, t, models, views, inplanes, relative_to_ray)
        labels = torch.tensor([class_of[i] + 1 for i in obj_ids.tolist()])
        ground_truth.append(
            {"boxes": (boxes * scale).float(), "labels": labels, "views": view_idx, "inplanes": inplane_idx}
        )
        labels_in_range.append(in_range)
    outputs = oracle_outputs(PRIORS, ground_truth, len(class_of), len(views), len(inplanes))
    detections = decoder.decode(outputs, K, (WIDTH, HEIGHT))

    found, R_est, t_est, pool_min, assigned = [], [], [], [], []
    for (obj_ids, R, t, boxes), det, gt in zip(images, detections, ground_truth):
        # an instance whose only default box another instance overlaps more gets none (as in training)
        matched, positive = match_default_boxes(PRIORS, gt["boxes"])
        has_box = torch.zeros(len(obj_ids), dtype=torch.bool)
        has_box[matched[positive]] = True
        assigned.append(has_box)
        same_object = obj_ids[:, None] == det.obj_ids[None, :]
        iou = torch.where(same_object, box_iou(boxes.float(), det.boxes), 0.0)
        found.append((iou.max(dim=1).values > 0.99) & (len(det) == int(has_box.sum())))
        match = iou.argmax(dim=1)
        R_est.append(det.best_R[match].double())
        t_est.append(det.best_t[match].double())
        pool_min.append(geodesic_angle(det.pool_R[match].double(), R[:, None]).amin(dim=1))
    obj_ids, R_gt, t_gt = (torch.cat([image[i] for image in images]) for i in range(3))
    R_est, t_est = torch.cat(R_est), torch.cat(t_est)
    rot_deg, trans_m = pose_errors(models, obj_ids, R_est, t_est, R_gt, t_gt)
    assigned = torch.cat(assigned)
    return {
        "found": torch.cat(found) | ~assigned,
        "assigned": assigned,
        "rot_deg": rot_deg,
        "trans_m": trans_m,
        "in_range": torch.cat(labels_in_range),
        "pool_min_deg": torch.rad2deg(torch.cat(pool_min)),
        "obj_ids": obj_ids,
        "R_est": R_est,
        "t_est": t_est,
        "R_gt": R_gt,
        "t_gt": t_gt,
    }


def summary(name, result):
    rot, trans = result["rot_deg"], result["trans_m"] * 1000
    rel = result["trans_m"] / result["t_gt"].norm(dim=1)
    q = lambda x, p: float(torch.quantile(x.double(), p))
    print(
        f"\n{name}: n={len(rot)} without default box {(~result['assigned']).sum()} "
        f"found={result['found'].float().mean():.3f} "
        f"rot deg median {q(rot, 0.5):.2f} p95 {q(rot, 0.95):.2f} max {rot.max():.2f} | "
        f"trans mm median {q(trans, 0.5):.1f} p95 {q(trans, 0.95):.1f} max {trans.max():.1f} | "
        f"trans/dist median {q(rel, 0.5):.4f} p95 {q(rel, 0.95):.4f} max {rel.max():.4f} | labels coverable {result['in_range'].float().mean():.3f}"
    )


@pytest.fixture(scope="module")
def decoders(lmo_models, table_cache):
    """OutputDecoders per (view level, off-axis) over the eight LM-O objects."""
    made = {}

    def decoder(level, off_axis, box_fit_iterations=3):
        key = level, off_axis, box_fit_iterations
        if key not in made:
            made[key] = OutputDecoder.from_models(
                PRIORS,
                S,
                sorted(lmo_models),
                lmo_models,
                view_sphere(level),
                inplane_angles(),
                DecoderConfig(cache_dir=str(table_cache), off_axis=off_axis, box_fit_iterations=box_fit_iterations,
                              score_threshold=0.5),
            )
        return made[key]

    return decoder


@pytest.mark.parametrize(
    "level", [2, pytest.param(1, marks=pytest.mark.slow), pytest.param(3, marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("off_axis", [False, True])
def test_oracle_recovers_synthetic_poses(decoders, lmo_models, level, off_axis):
    """Labels taken the way the correction assumes (relative to the optical axis without it, to the ray
    with it): every instance is found and its best hypothesis lies within the view covering radius + half
    an in-plane step. Translation: measured p95 of |t error| / distance 0.03-0.05 at levels 2-3."""
    K, images = synthetic_instances(lmo_models, num_images=20, seed=level)
    result = run_oracle(decoders(level, off_axis), lmo_models, K, images, relative_to_ray=off_axis)
    summary(f"synthetic level {level} off_axis={off_axis}", result)
    assert result["found"].all()
    bound = math.degrees(covering_radius(level) + INPLANE_STEP / 2)
    # an instance without a default box (another one overlaps it more) cannot be detected: no bound for it
    in_range = result["in_range"] & result["assigned"]
    # With the correction, the ray is that of the estimated translation, not the true one: a small extra, and
    # no bound where the image cuts the object's box (boxes are cut to the image as training labels them, see
    # projected_boxes): its translation, read from fewer sides, is looser (measured: up to 9.1 deg at level 3).
    slack = 0.5 if off_axis else 1e-3
    boxes = torch.cat([image[3] for image in images])
    cut = ((boxes[:, :2] <= BORDER_MARGIN) | (boxes[:, 2:] >= torch.tensor([WIDTH, HEIGHT]) - BORDER_MARGIN)).sum(1)
    bounded = in_range & (cut == 0) if off_axis else in_range
    assert (result["rot_deg"][bounded] <= bound + slack).all(), result["rot_deg"][bounded].max()
    if level == 3 and off_axis:
        # Ray-relative labels (the default) of the sampler's poses: as good as the on-axis ones were when the
        # sampler drew on-axis poses (median 3.6, p95 4.7 deg); measured median 3.4, p95 4.7 deg.
        rot = result["rot_deg"]
        assert rot.median() <= 4.0 and torch.quantile(rot, 0.95) <= 6.0, (rot.median(), torch.quantile(rot, 0.95))
    if level >= 2:
        # the depth of an object cut on one side comes from the other axis (looser: one axis's extent moves more
        # with the rotation's error than the diagonal); one cut on more sides may have no whole axis: no bound
        relative = result["trans_m"] / result["t_gt"].norm(dim=1)
        whole, one_axis = relative[in_range & (cut == 0)], relative[in_range & (cut == 1)]
        print(f"trans/dist: whole boxes n={len(whole)} median {whole.median():.4f} p90 {torch.quantile(whole, 0.9):.4f}; "
              f"cut on one side n={len(one_axis)} median {one_axis.median():.4f}")
        assert whole.median() < 0.025 and torch.quantile(whole, 0.9) < 0.06, whole
        assert one_axis.median() < 0.05, one_axis


def test_box_fit_reduces_the_off_axis_translation_bias(decoders, lmo_models):
    """The reference table alone assumes the on-axis box: fitting the projected box must cut the median
    translation error at least in half on synthetic scenes (measured: 53 -> 10 mm at level 2)."""
    K, images = synthetic_instances(lmo_models, num_images=20, seed=2)
    table_only = run_oracle(decoders(2, False, 0), lmo_models, K, images, relative_to_ray=False)
    fitted = run_oracle(decoders(2, False, 3), lmo_models, K, images, relative_to_ray=False)
    summary("synthetic level 2, table translation only", table_only)
    assert torch.equal(table_only["rot_deg"], fitted["rot_deg"])
    assert fitted["trans_m"].median() < 0.5 * table_only["trans_m"].median()


def test_off_axis_correction_must_match_the_labels(decoders, lmo_models):
    """Correcting optical-axis labels (or not correcting ray labels) turns poses by the off-axis angle, up to
    ~30 deg at LM-O's image corners: both mismatches are clearly worse than the matched settings."""
    K, images = synthetic_instances(lmo_models, num_images=20, seed=7)
    matched = [run_oracle(decoders(2, c), lmo_models, K, images, relative_to_ray=c) for c in (False, True)]
    mismatched = [
        run_oracle(decoders(2, c), lmo_models, K, images, relative_to_ray=not c) for c in (False, True)
    ]
    for result in matched + mismatched:
        assert result["found"].all() and result["assigned"].float().mean() > 0.9
    for result in mismatched:
        summary("mismatched", result)
    bound = math.degrees(covering_radius(2) + INPLANE_STEP / 2)
    for result in mismatched:
        assert result["rot_deg"].max() > bound + 5
        assert result["rot_deg"].median() > max(m["rot_deg"].median() for m in matched)


def test_symmetric_eggbox_uses_only_its_canonical_views(decoders, lmo_models):
    """Eggbox (obj 10, a 180 deg symmetry): the decoder masks the views of the redundant half, every
    oracle label falls in the kept half, and the best pose is right modulo the symmetry, also for GT poses
    on the other half of the sphere."""
    decoder = decoders(2, False)
    c = decoder.obj_ids.tolist().index(10)
    mask = decoder.view_masks[c]
    assert 0 < mask.sum() < len(mask)
    K, images = synthetic_instances({10: lmo_models[10]}, num_images=20, seed=10)
    views = pose_labels(
        torch.cat([im[0] for im in images]),
        torch.cat([im[1] for im in images]),
        torch.cat([im[2] for im in images]),
        lmo_models,
        decoder.views,
        decoder.inplanes,
        False,
    )[0]
    assert mask[views].all()
    result = run_oracle(decoder, lmo_models, K, images, relative_to_ray=False)
    summary("eggbox level 2", result)
    assert result["found"].all()
    bound = math.degrees(covering_radius(2) + INPLANE_STEP / 2)
    assert (result["rot_deg"][result["in_range"]] <= bound + 1e-3).all()
    # Some GT poses are the symmetric twin of their canonical pose, so they are only right modulo symmetry.
    plain = torch.rad2deg(geodesic_angle(result["R_est"], result["R_gt"]))
    assert (plain > 90).any()


def lmo_instances(lmo_dir, models):
    """The 20 real LM-O frames' ground truth with BOP's bbox_obj boxes as ssd6d.data.bop reads them (pixel
    edges, as a network trained on this project's boxes predicts them); their K (all frames share it)."""
    frames = load_scene(lmo_dir, 2)
    Ks = np.stack([f.K for f in frames])
    assert np.allclose(Ks, Ks[0])
    images = []
    for frame in frames:
        inst = [i for i in frame.instances if i.obj_id in models and i.bbox_obj[2] > i.bbox_obj[0]]
        # BOP stores R with ~1e-3 rounding: project onto SO(3) (SVD) so the label code accepts it
        u, _, vt = np.linalg.svd(np.stack([i.R for i in inst]))
        images.append(
            (
                torch.tensor([i.obj_id for i in inst]),
                torch.from_numpy(u @ vt),
                torch.from_numpy(np.stack([i.t for i in inst])),
                torch.from_numpy(np.stack([i.bbox_obj for i in inst])),
            )
        )
    return torch.from_numpy(Ks[0]), images


def test_bop_boxes_as_read_agree_with_the_projected_mesh(lmo_dir):
    """BOP's boxes count pixel indices (w = last - first column), ours are pixel edges (x2 = last column + 1,
    as ssd6d.data.synthetic_scenes's boxes and the network's targets); ssd6d.data.bop converts at the file. Against the
    full meshes' projection (trimesh vertices, K), on LM-O's instances inside the image, every side of
    bbox_obj as read agrees on average. Read as x + w (1 px short at x2, y2), the box-to-depth step was
    biased by ~1 % (~+17 mm on LM-O), which halved the ADD < 0.1 d rate of every oracle setting."""
    models = load_models(lmo_dir)
    offsets = []
    for frame in load_scene(lmo_dir, 2):
        for inst in frame.instances:
            X = models[inst.obj_id].mesh.vertices @ inst.R.T + inst.t
            uv = X[:, :2] / X[:, 2:] * frame.K[[0, 1], [0, 1]] + frame.K[:2, 2]
            box = np.concatenate([uv.min(0), uv.max(0)])
            if inst.bbox_obj[2] > inst.bbox_obj[0] and (box[:2] >= 0).all() and box[2] < 639 and box[3] < 479:
                offsets.append(inst.bbox_obj - box)
    mean = np.mean(offsets, axis=0)
    assert len(offsets) > 100
    np.testing.assert_allclose(mean, np.zeros(4), atol=0.1)


@pytest.mark.parametrize(
    "level, off_axis",
    [
        (3, True),
        pytest.param(3, False, marks=pytest.mark.slow),
        pytest.param(2, False, marks=pytest.mark.slow),
        pytest.param(2, True, marks=pytest.mark.slow),
    ],
)
def test_oracle_on_real_lmo_ground_truth(decoders, lmo_models, lmo_dir, level, off_axis):
    """Real poses and BOP's boxes (read as pixel edges): every instance is found; with in-range labels the best
    pose is within the sampling bound; most best poses already pass ADD(-S) < 10 % of the diameter.

    Measured ADD < 0.1 d at level 3: 0.720 with ray-relative labels (off_axis=True, the default), 0.764 with
    on-axis ones; the gap is mostly LM-O's 8/157 ray-relative in-plane angles beyond the +-45 deg bins (2/157
    on-axis). With BOP's boxes read as x + w (1 px short at x2, y2) it was 0.389 and 0.465."""
    K, images = lmo_instances(lmo_dir, lmo_models)
    result = run_oracle(decoders(level, off_axis), lmo_models, K, images, relative_to_ray=off_axis)
    summary(f"LM-O level {level} off_axis={off_axis}", result)
    assert result["found"].all()
    bound = math.degrees(covering_radius(level) + INPLANE_STEP / 2)
    in_range = result["in_range"]
    assert (result["rot_deg"][in_range] <= bound + 0.5).all()
    # 1000 vertices per mesh keep ADD-S's nearest-neighbour search fast (within ~1 mm of all vertices)
    rng = np.random.default_rng(0)
    points = {
        i: torch.from_numpy(m.mesh.vertices[rng.choice(len(m.mesh.vertices), 1000, replace=False)])
        for i, m in lmo_models.items()
    }
    add_ok, adds_ok = [], []
    for i, obj_id in enumerate(result["obj_ids"].tolist()):
        args = (result["R_est"][i], result["t_est"][i], result["R_gt"][i], result["t_gt"][i], points[obj_id])
        limit = 0.1 * lmo_models[obj_id].diameter
        add_ok.append(add(*args).item() < limit)
        symmetric = lmo_models[obj_id].is_symmetric
        adds_ok.append((adds(*args) if symmetric else add(*args)).item() < limit)
    add_ok, adds_ok = torch.tensor(add_ok), torch.tensor(adds_ok)
    print(
        f"LM-O level {level} off_axis={off_axis}: ADD<0.1d {add_ok.float().mean():.3f}, "
        f"ADD(-S for 10, 11)<0.1d {adds_ok.float().mean():.3f}, in-range labels {in_range.sum()}/{len(in_range)}"
    )
    assert adds_ok.float().mean() > (0.5 if level == 3 else 0.4)
    if level == 3:  # ray-relative labels (the default) as good as the on-axis ones
        assert add_ok.float().mean() >= 0.65, add_ok.float().mean()
