"""Rescoring detections by the verification of their chosen poses (refine.rescore)."""

import torch

from ssd6d.infer import Detections
from ssd6d.pipeline import rescored


def test_rescored_multiplies_the_scores_and_reorders_every_field():
    n, pool = 3, 4
    detections = Detections(torch.arange(n * 4, dtype=torch.float32).reshape(n, 4), torch.tensor([1, 5, 1]),
                            torch.tensor([0.9, 0.8, 0.5]), torch.eye(3).expand(n, pool, 3, 3).clone(),
                            torch.rand(n, pool, 3), torch.rand(n, pool), torch.tensor([0, 3, 2]))
    out = rescored(detections, torch.tensor([0.2, 0.9, 0.6], dtype=torch.float64))
    assert torch.allclose(out.scores, torch.tensor([0.72, 0.3, 0.18]))  # 0.8 * 0.9, 0.5 * 0.6, 0.9 * 0.2
    assert out.scores.dtype == torch.float32
    assert out.obj_ids.tolist() == [5, 1, 1] and out.best.tolist() == [3, 2, 0]
    assert torch.equal(out.boxes, detections.boxes[[1, 2, 0]]) and torch.equal(out.pool_t, detections.pool_t[[1, 2, 0]])
