"""ssd6d.model.export / export_checkpoint: shipping copies of checkpoints (fp16 weights, objects, no
optimiser state)."""

import shutil

import pytest
import torch

from model.tiny_checkpoint import MODEL_CONFIG, tiny_meta
from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.data.bop import load_models
from ssd6d.model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from ssd6d.model.export import export_checkpoint, main
from ssd6d.model.objects import checkpoint_models
from ssd6d.model.ssd6d import build_ssd6d

OBJ_IDS = [1, 9]


def meta(root):
    return tiny_meta(OBJ_IDS, root)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A checkpoint with optimiser state and objects, its network, and a copy of its dataset."""
    folder = tmp_path_factory.mktemp("export")
    root = folder / "dataset"
    shutil.copytree(LMO_DEMO_ROOT, root)
    torch.manual_seed(0)
    net = build_ssd6d(**MODEL_CONFIG)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    net.train()(torch.rand(2, 3, 64, 64))["cls_logits"].sum().backward()  # BatchNorm statistics, Adam state
    optimizer.step()
    net.eval()
    path = save_checkpoint(folder / "best.pt", net, MODEL_CONFIG, meta(root), optimizer, step=5,
                           extra={"best": 0.25}, objects=load_models(root, obj_ids=OBJ_IDS))
    return path, net, root


def test_fp16_export_drops_training_state_and_gives_the_same_outputs(trained, tmp_path):
    path, net, _ = trained
    out = export_checkpoint(path, tmp_path / "ship.pt", fp16=True)
    source, shipped = read_checkpoint(path), read_checkpoint(out)
    assert shipped["optimizer"] is None and shipped["scheduler"] is None
    assert shipped["meta"] == source["meta"] and shipped["step"] == 5 and shipped["extra"] == {"best": 0.25}
    floating = [v for v in shipped["state_dict"].values() if v.is_floating_point()]
    assert floating and all(v.dtype == torch.float16 for v in floating)
    assert out.stat().st_size < 0.6 * path.stat().st_size
    for a, b in zip(source["objects"], shipped["objects"]):
        assert a["name"] == b["name"] and torch.equal(a["vertices"], b["vertices"])
        assert torch.equal(a["faces"], b["faces"]) and torch.equal(a["vertex_colors"], b["vertex_colors"])
    loaded, _ = load_checkpoint(out)
    assert all(p.dtype == torch.float32 for p in loaded.state_dict().values() if p.is_floating_point())
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        expected, got = net(images), loaded(images)
    for key in expected:
        torch.testing.assert_close(got[key], expected[key], atol=2e-2, rtol=1e-2)
    full = export_checkpoint(path, tmp_path / "fp32.pt")  # without fp16 the weights are kept exactly
    for key, value in read_checkpoint(full)["state_dict"].items():
        assert torch.equal(value, source["state_dict"][key])


def test_export_adds_objects_to_a_checkpoint_without_them(trained, tmp_path):
    _, net, root = trained
    bare = save_checkpoint(tmp_path / "bare.pt", net, MODEL_CONFIG, meta(tmp_path / "moved"))
    with pytest.raises(FileNotFoundError, match="bare.pt carries no object models"):
        export_checkpoint(bare, tmp_path / "out.pt")
    out = export_checkpoint(bare, tmp_path / "out.pt", dataset_root=root, max_faces=1000)
    models = checkpoint_models(read_checkpoint(out))
    assert sorted(models) == OBJ_IDS and all(len(m.mesh.faces) <= 1000 for m in models.values())
    assert models[1].diameter == pytest.approx(load_models(root, obj_ids=[1])[1].diameter)


def test_a_weight_beyond_float16_is_refused(trained, tmp_path):
    _, net, root = trained
    big = build_ssd6d(**MODEL_CONFIG)
    big.load_state_dict(net.state_dict())
    with torch.no_grad():
        next(big.parameters()).view(-1)[0] = 1e6
    path = save_checkpoint(tmp_path / "big.pt", big, MODEL_CONFIG, meta(root),
                           objects=load_models(root, obj_ids=OBJ_IDS))
    with pytest.raises(ValueError, match="do not fit float16"):
        export_checkpoint(path, tmp_path / "out.pt", fp16=True)
    assert not (tmp_path / "out.pt").exists()


def test_cli_writes_and_reports_the_size(trained, tmp_path, capsys):
    path, _, _ = trained
    assert main([str(path), str(tmp_path / "ship.pt"), "--fp16", "--max-faces", "3000"]) == 0
    printed = capsys.readouterr().out
    assert f"{tmp_path / 'ship.pt'}: " in printed and " MB (weights " in printed and "2 objects" in printed
    assert "ape " in printed and "duck " in printed
    assert all(len(e["faces"]) <= 3000 for e in read_checkpoint(tmp_path / "ship.pt")["objects"])
