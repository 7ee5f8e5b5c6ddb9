"""ssd6d.ablation: the pool ablation over a tiny demo run's synthetic test split (checkpoint of 4 training
steps, 2 test images with depth): one row per setting, pool sizes reach the detector, the unrefined pose
does not depend on the pool, rgbd is skipped without depth, tables round-trip, bad settings are named."""

import shutil

import pytest
from tiny_demo import tiny_demo_run

from ssd6d import ablation
from ssd6d.ablation import mean_over_objects, pool_ablation, read_ablation_csv
from ssd6d.data.bop import read_results_csv

# Tiny infer options: every box above threshold 0, two per image, no reference-table cache in $HOME.
INFER = {
    "score_threshold": 0.0,
    "nms_iou": 0.45,
    "top_k": 2,
    "pre_nms_top_k": 100,
    "top_views": 3,
    "top_inplanes": 3,
    "off_axis": True,
    "box_fit_iterations": 3,
    "z_ref": 0.5,
    "cache_dir": None,
}




@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    return tiny_demo_run(tmp_path_factory.getbasetemp())


def test_every_setting_is_detected_written_and_evaluated(demo_run, tmp_path, monkeypatch):
    built, build_detector = [], ablation.build_detector

    def recording_build_detector(*args, **kwargs):
        detector, meta, models = build_detector(*args, **kwargs)
        built.append(detector.decoder.pool_size)
        return detector, meta, models

    monkeypatch.setattr(ablation, "build_detector", recording_build_detector)
    out = tmp_path / "ablation"
    result = pool_ablation(
        demo_run / "checkpoints" / "best.pt",
        demo_run / "test_data",
        pool_sizes=[(1, 1), (2, 2)],
        refine_modes=("none", "rgb"),
        infer=INFER,
        out_dir=out,
    )
    rows = result["rows"]
    assert built == [1, 4]  # the detector's pools are V x R
    assert [(r["views"], r["inplanes"], r["pool"], r["refine"]) for r in rows] == [
        (1, 1, 1, "none"),
        (1, 1, 1, "rgb"),
        (2, 2, 4, "none"),
        (2, 2, 4, "rgb"),
    ]
    assert result["notes"] == []
    for r in rows:
        estimates = read_results_csv(out / f"V{r['views']}_R{r['inplanes']}_{r['refine']}" / "results.csv")
        assert r["estimates"] == len(estimates) == 4  # top_k 2 at threshold 0, 2 images
        assert (out / f"V{r['views']}_R{r['inplanes']}_{r['refine']}" / "eval" / "metrics.md").is_file()
        assert all(r[m] is None or 0.0 <= r[m] <= 1.0 for m in ("VSS", "ADD", "ADD-S", "F1"))

    # Unrefined, each detection keeps its top-scored hypothesis: the same pose whatever the pool size.
    small, large = (read_results_csv(out / f"V{v}_R{v}_none" / "results.csv") for v in (1, 2))
    for a, b in zip(small, large):
        assert (a.im_id, a.obj_id, a.score) == (b.im_id, b.obj_id, b.score)
        assert a.R == pytest.approx(b.R, abs=1e-6) and a.t == pytest.approx(b.t, abs=1e-6)

    saved = read_ablation_csv(out / "ablation.csv")
    assert [(s["views"], s["refine"], s["estimates"]) for s in saved] == [
        (r["views"], r["refine"], r["estimates"]) for r in rows
    ]
    assert (out / "ablation.md").read_text() == result["markdown"]
    assert result["markdown"].count("\n| ") == 1 + len(rows)  # header and one line per setting


def test_rgbd_is_skipped_with_a_note_when_the_split_has_no_depth(demo_run, tmp_path):
    data = shutil.copytree(demo_run / "test_data", tmp_path / "no_depth")
    for depth in data.glob("test/*/depth"):
        shutil.rmtree(depth)
    result = pool_ablation(
        demo_run / "checkpoints" / "best.pt",
        data,
        pool_sizes=[(1, 1)],
        refine_modes=("none", "rgbd"),
        infer=INFER,
        out_dir=tmp_path / "out",
    )
    assert [r["refine"] for r in result["rows"]] == ["none"]
    assert result["notes"] == [f"rgbd skipped: 2 of 2 images of {data / 'test'} have no depth image"]
    assert result["notes"][0] in (tmp_path / "out" / "ablation.md").read_text()


def test_mean_over_objects_ignores_objects_without_a_value():
    paper = {"ape": {"VSS": 0.5, "ADD": None}, "duck": {"VSS": 0.8, "ADD": None}, "glue": {"VSS": None}}
    assert mean_over_objects(paper, "VSS") == pytest.approx(0.65)
    assert mean_over_objects(paper, "ADD") is None


@pytest.mark.parametrize(
    ("pools", "modes", "match"),
    [
        ([(0, 3)], ("none",), r"pool_sizes must be \(views, inplanes\) pairs of positive integers"),
        ([(3, 3, 1)], ("none",), "pool_sizes must be"),
        (
            [(1, 1)],
            ("icp",),
            r"refine_modes must be a non-empty subset of \('none', 'rgb', 'rgbd'\), got \['icp'\]",
        ),
    ],
)
def test_bad_settings_are_named(tmp_path, pools, modes, match):
    with pytest.raises(ValueError, match=match):
        pool_ablation(tmp_path / "x.pt", tmp_path, pool_sizes=pools, refine_modes=modes, out_dir=tmp_path)


def test_reading_a_missing_or_foreign_table_fails_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="no ablation table"):
        read_ablation_csv(tmp_path / "ablation.csv")
    (tmp_path / "ablation.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"expected the columns \['views'"):
        read_ablation_csv(tmp_path / "ablation.csv")


def test_the_command_line_gives_pool_ablation_its_settings(tmp_path, monkeypatch):
    """key=value pairs over AblationSettings, whose defaults pool_ablation shares; unknown keys and missing
    inputs are usage errors."""
    seen = {}
    monkeypatch.setattr(ablation, "pool_ablation", lambda **kw: seen.update(kw) or {"markdown": ""})
    ablation.main(["checkpoint=c.pt", "dataset_root=d", "pool_sizes=[[2,3]]", "infer.top_k=5", f"out_dir={tmp_path}"])
    assert seen == {"checkpoint": "c.pt", "dataset_root": "d", "split": "test", "pool_sizes": [(2, 3)],
                    "refine_modes": ["none", "rgb", "rgbd"], "infer": {"top_k": 5}, "refine": {}, "out_dir": tmp_path,
                    "models_subdir": "models"}
    with pytest.raises(SystemExit, match="dataset_root is missing"):
        ablation.main(["checkpoint=c.pt"])
    with pytest.raises(SystemExit, match="pool_size"):
        ablation.main(["checkpoint=c.pt", "dataset_root=d", "pool_size=[[1,1]]"])
