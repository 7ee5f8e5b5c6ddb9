"""ssd6d.model.checkpoint, format 2: the objects a checkpoint carries (meshes, models_info entries, names),
mesh decimation, reading version 1 files, and named (shipped) checkpoints."""

import io
import shutil

import numpy as np
import pytest
import torch
import trimesh

from model.tiny_checkpoint import MODEL_CONFIG, tiny_meta
from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.data.bop import load_models
from ssd6d.model import checkpoint as ckpt
from ssd6d.model.checkpoint import read_checkpoint, resolve_checkpoint, save_checkpoint, shipped_checkpoints
from ssd6d.model.objects import (
    checkpoint_models,
    checkpoint_object_names,
    decimate_mesh,
    models_for_checkpoint,
    object_entries,
    object_name,
)
from ssd6d.model.ssd6d import build_ssd6d

OBJ_IDS = [1, 11]  # ape, glue (symmetric) of the demo models shipped in the package


def meta(root):
    return tiny_meta(OBJ_IDS, root)


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return build_ssd6d(**MODEL_CONFIG).eval()


@pytest.fixture(scope="module")
def demo_models():
    return load_models(LMO_DEMO_ROOT, obj_ids=OBJ_IDS)


def test_objects_round_trip_through_a_weights_only_file(net, demo_models, tmp_path):
    path = save_checkpoint(tmp_path / "a.pt", net, MODEL_CONFIG, meta(tmp_path / "gone"), objects=demo_models)
    raw = torch.load(path, weights_only=True)  # plain containers and tensors only
    assert raw["version"] == 2 and [e["obj_id"] for e in raw["objects"]] == OBJ_IDS
    entry = raw["objects"][0]
    assert (entry["vertices"].dtype, entry["faces"].dtype, entry["vertex_colors"].dtype) == (
        torch.float32, torch.int32, torch.uint8)
    payload = read_checkpoint(path)
    assert checkpoint_object_names(payload) == {1: "ape", 11: "glue"}
    models = checkpoint_models(payload)
    for obj_id, original in demo_models.items():
        got = models[obj_id]
        np.testing.assert_allclose(got.mesh.vertices, original.mesh.vertices, atol=1e-7)  # float32 metres
        np.testing.assert_array_equal(got.mesh.faces, original.mesh.faces)
        np.testing.assert_array_equal(got.mesh.visual.vertex_colors, original.mesh.visual.vertex_colors)
        assert got.mesh.visual.kind == "vertex"
        assert got.diameter == pytest.approx(original.diameter)
        np.testing.assert_allclose(got.bbox_min, original.bbox_min)
        np.testing.assert_allclose(got.bbox_size, original.bbox_size)
        np.testing.assert_allclose(got.symmetries_discrete, original.symmetries_discrete)
        assert got.is_symmetric == original.is_symmetric
    assert models[11].symmetries_discrete.shape == (1, 4, 4)
    # the dataset_root in meta does not exist: the stored objects are used
    assert sorted(models_for_checkpoint(payload)) == OBJ_IDS


def test_an_explicit_dataset_root_wins_over_the_stored_objects(net, demo_models, tmp_path):
    entries = object_entries(demo_models, OBJ_IDS, max_faces=2000)
    assert [len(e["faces"]) <= 2000 < e["source_faces"] for e in entries] == [True, True]
    path = save_checkpoint(tmp_path / "a.pt", net, MODEL_CONFIG, meta(tmp_path / "gone"), objects=entries)
    payload = read_checkpoint(path)
    stored = models_for_checkpoint(payload)
    given = models_for_checkpoint(payload, LMO_DEMO_ROOT)
    for obj_id in OBJ_IDS:
        assert len(stored[obj_id].mesh.faces) <= 2000
        assert len(given[obj_id].mesh.faces) == len(demo_models[obj_id].mesh.faces)


def test_version_1_files_still_read_and_take_their_models_from_the_dataset(net, tmp_path):
    root = tmp_path / "dataset"
    shutil.copytree(LMO_DEMO_ROOT, root)
    path = save_checkpoint(tmp_path / "old.pt", net, MODEL_CONFIG, meta(root))
    payload = torch.load(path, weights_only=True)
    del payload["objects"]
    torch.save(dict(payload, version=1), path)  # as written before format 2
    payload = read_checkpoint(path)
    assert payload["objects"] is None and checkpoint_models(payload) is None
    assert checkpoint_object_names(payload) == {1: "ape", 11: "glue"}
    assert sorted(models_for_checkpoint(payload, where=str(path))) == OBJ_IDS
    shutil.rmtree(root)
    with pytest.raises(FileNotFoundError, match="old.pt carries no object models.*give dataset_root"):
        models_for_checkpoint(payload, where=str(path))
    torch.save(dict(payload, version=3), path)
    with pytest.raises(ValueError, match="version 3 is not supported"):
        read_checkpoint(path)


def test_objects_must_cover_the_classes(net, demo_models, tmp_path):
    with pytest.raises(KeyError, match=r"no object model for ids \[11\]"):
        save_checkpoint(tmp_path / "a.pt", net, MODEL_CONFIG, meta(tmp_path), objects={1: demo_models[1]})
    entries = object_entries(demo_models, [1])
    with pytest.raises(ValueError, match=r"no object entry for obj_ids \[11\]"):
        save_checkpoint(tmp_path / "a.pt", net, MODEL_CONFIG, meta(tmp_path), objects=entries)
    broken = [dict(e, faces=e["faces"] + 10**6) for e in object_entries(demo_models)]
    with pytest.raises(ValueError, match="faces .* int indexing them"):
        save_checkpoint(tmp_path / "a.pt", net, MODEL_CONFIG, meta(tmp_path), objects=broken)
    assert not (tmp_path / "a.pt").exists()


def test_object_names_follow_linemod():
    names = [object_name(i) for i in (1, 2, 8, 10, 15, 16)]
    assert names == ["ape", "benchvise", "driller", "eggbox", "phone", "obj_16"]


def test_decimation_keeps_shape_and_colours_within_budget():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 faces
    vertices, faces = sphere.vertices, sphere.faces
    colors = np.zeros((len(vertices), 4), np.uint8)
    colors[:, 0] = np.round((vertices[:, 2] + 0.1) / 0.2 * 255)  # red grows with z
    colors[:, 3] = 255
    v, f, c = decimate_mesh(vertices, faces, colors, max_faces=2000)
    assert 1500 <= len(f) <= 2000
    assert f.min() >= 0 and f.max() == len(v) - 1 and len(np.unique(f)) == len(v)  # no unused vertex
    radius = np.linalg.norm(v, axis=1)
    assert np.abs(radius - 0.1).max() < 0.005  # still on the sphere
    decimated = trimesh.Trimesh(v, f, process=False)
    assert decimated.volume == pytest.approx(sphere.volume, rel=0.03)
    assert np.abs(c[:, 0].astype(float) - (v[:, 2] + 0.1) / 0.2 * 255).max() < 6  # the colour found there
    assert (c[:, 3] == 255).all()
    same = decimate_mesh(vertices, faces, colors, max_faces=len(faces))  # within budget: unchanged
    np.testing.assert_array_equal(same[0], vertices)
    np.testing.assert_array_equal(same[1], faces)
    with pytest.raises(ValueError, match="max_faces"):
        decimate_mesh(vertices, faces, colors, max_faces=2)


def test_lmo_objects_are_stored_whole_in_a_few_megabytes(lmo_dir):
    models = load_models(lmo_dir)
    entries = object_entries(models)
    assert [e["obj_id"] for e in entries] == [1, 5, 6, 8, 9, 10, 11, 12]
    assert all(len(e["faces"]) == e["source_faces"] == len(models[e["obj_id"]].mesh.faces) for e in entries)
    buffer = io.BytesIO()
    torch.save(entries, buffer)
    assert 3e6 < buffer.tell() < 5e6  # 4.3 MB as float32 / int32 / uint8 RGBA


def test_named_checkpoints_resolve_from_the_shipped_folder(net, tmp_path, monkeypatch):
    shipped = tmp_path / "assets"
    shipped.mkdir()
    monkeypatch.setattr(ckpt, "SHIPPED_CHECKPOINT_DIR", shipped)
    with pytest.raises(ValueError, match=r"'lmo' is neither a file nor .* available names: none"):
        resolve_checkpoint("lmo")
    for name in ("lmo", "tless"):
        save_checkpoint(shipped / f"{name}.pt", net, MODEL_CONFIG, meta(tmp_path))
    assert shipped_checkpoints() == {"lmo": shipped / "lmo.pt", "tless": shipped / "tless.pt"}
    assert resolve_checkpoint("lmo") == shipped / "lmo.pt"
    with pytest.raises(ValueError, match="'ycbv' is neither a file .* available names: lmo, tless"):
        resolve_checkpoint("ycbv")
    with pytest.raises(FileNotFoundError, match="runs/best.pt does not exist .* names: lmo, tless"):
        resolve_checkpoint("runs/best.pt", base_dir=tmp_path)
    own = save_checkpoint(tmp_path / "mine.pt", net, MODEL_CONFIG, meta(tmp_path))
    assert resolve_checkpoint("mine.pt", base_dir=tmp_path) == own  # a path wins, relative to base_dir
    assert resolve_checkpoint(own) == own
