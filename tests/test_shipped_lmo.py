"""The shipped LM-O checkpoint (``checkpoint=lmo``, trained by ``+exp=lmo_cpu`` on renders only) on the 20 real
frames of the LM-O slice (SSD6D_LMO_DIR), network poses (refine=none, about 1.2 min) and refined ones (refine=rgb
with the default 12 x 3 pools, about 4.5 min) scored by BOP'19 rules: floors a
little under what it scored (docs/lmo_cpu.md), so a change that loses real-photo accuracy in detection,
decoding, refinement or verification fails here."""

import numpy as np
import pytest

from ssd6d.model.checkpoint import read_checkpoint, resolve_checkpoint
from ssd6d import pipeline

# docs/lmo_cpu.md: the shipped file (trained on tiles) scored F1 0.465, AR_MSPD 0.105, AR_MSSD 0.005 on the
# slice (refine=none) and F1 0.465, AR_MSPD 0.196, AR_MSSD 0.061 with refine=rgb
FLOORS = {"none": {"F1": 0.42, "AR_MSPD": 0.09, "AR_MSSD": 0.003},
          "rgb": {"F1": 0.42, "AR_MSPD": 0.17, "AR_MSSD": 0.05}}
INFER = {"score_threshold": 0.3, "top_k": 20, "off_axis": True}


def test_shipped_checkpoint_is_self_contained_and_small():
    path = resolve_checkpoint("lmo")
    assert path.stat().st_size < 50e6
    payload = read_checkpoint(path)
    assert payload["meta"]["obj_ids"] == [1, 5, 6, 8, 9, 10, 11, 12] and payload["meta"]["tiles"] == 3
    assert [entry["name"] for entry in payload["objects"]] == ["ape", "can", "cat", "driller", "duck", "eggbox",
                                                                "glue", "holepuncher"]


@pytest.mark.slow
@pytest.mark.parametrize("refine", sorted(FLOORS))
def test_shipped_checkpoint_on_the_real_frames(lmo_dir, tmp_path, refine):
    report = pipeline.test_checkpoint("lmo", lmo_dir, tmp_path, INFER, "test", refine, overlays=False)
    f1 = np.mean([row["F1"] for row in report["paper"].values()])
    scores = {"F1": f1, "AR_MSPD": report["bop"]["AR_MSPD"], "AR_MSSD": report["bop"]["AR_MSSD"]}
    print(scores)
    for name, floor in FLOORS[refine].items():
        assert scores[name] >= floor, f"{name} {scores[name]:.3f} below its floor {floor}"
