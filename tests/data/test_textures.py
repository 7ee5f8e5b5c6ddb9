"""Procedural textures and random shapes (ssd6d.data.textures) against analytic areas, ranges and seeds."""

import math

import pytest
import torch

from ssd6d.data.textures import (
    ELLIPSE,
    POLYGON,
    RECTANGLE,
    procedural_textures,
    random_shape_alphas,
    shape_alphas,
    value_noise,
    waves,
)


def _shoelace(radii: torch.Tensor, angle: float) -> float:
    """Area of the polygon with vertices at ``radii`` from the origin, at angles angle + 2 pi i / P."""
    phi = angle + 2 * math.pi * torch.arange(len(radii), dtype=torch.float64) / len(radii)
    x, y = radii.double() * phi.cos(), radii.double() * phi.sin()
    return 0.5 * abs(float((x * y.roll(-1) - x.roll(-1) * y).sum()))


def test_shape_coverage_matches_analytic_areas():
    """Coverage sums to the area (the soft edge is a one-pixel ramp centred on the outline)."""
    radii = torch.tensor([30.0, 50.0, 40.0, 45.0, 35.0, 60.0, 38.0])
    kind = torch.tensor([ELLIPSE, RECTANGLE, POLYGON, ELLIPSE])
    centre = torch.tensor([[100.0, 100.0], [90.0, 110.0], [100.0, 95.0], [60.0, 140.0]])
    half_size = torch.tensor([[40.0, 20.0], [35.0, 15.0], [0.0, 0.0], [12.0, 5.0]])
    angle = torch.tensor([0.3, 1.1, 0.7, -0.4])
    alpha = shape_alphas(kind, centre, half_size, angle, radii.expand(4, -1), 200)
    assert alpha.shape == (4, 1, 200, 200) and alpha.min() >= 0 and alpha.max() <= 1
    expected = [math.pi * 40 * 20, 4 * 35 * 15, _shoelace(radii, 0.7), math.pi * 12 * 5]
    for got, want in zip(alpha.sum((1, 2, 3)).tolist(), expected):
        assert got == pytest.approx(want, rel=0.01)
    # anti-aliased: fractional coverage only on a thin band along the outline (~ perimeter pixels)
    soft = ((alpha > 0.02) & (alpha < 0.98)).flatten(1).sum(1).float()
    ellipse_perimeter = math.pi * (3 * 60 - math.sqrt((3 * 40 + 20) * (40 + 3 * 20)))  # Ramanujan
    assert 0.5 * ellipse_perimeter < soft[0] < 1.5 * ellipse_perimeter
    assert 0.5 * 4 * (35 + 15) < soft[1] < 1.5 * 4 * (35 + 15)


def test_random_shapes_stay_within_their_extent():
    generator = torch.Generator().manual_seed(0)
    S, extent = 96, (0.1, 0.4)
    alpha = random_shape_alphas(generator, 60, S, extent)
    assert alpha.shape == (60, 1, S, S) and alpha.min() >= 0 and alpha.max() <= 1
    inside = alpha[:, 0] > 0.5
    assert inside.flatten(1).any(1).all()  # centred in the image: never entirely outside
    rows, cols = inside.any(2), inside.any(1)
    span = torch.maximum(rows.sum(1), cols.sum(1)).float()
    assert span.max() <= extent[1] * S + 2
    assert span.max() >= 0.8 * extent[1] * S  # and they do get large
    again = random_shape_alphas(torch.Generator().manual_seed(0), 60, S, extent)
    assert torch.equal(alpha, again)


def test_value_noise_and_waves_span_the_unit_range():
    generator = torch.Generator().manual_seed(1)
    noise = value_noise(generator, 6, 64)
    assert noise.shape == (6, 1, 64, 64)
    assert torch.allclose(noise.amin((1, 2, 3)), torch.zeros(6)) and torch.allclose(noise.amax((1, 2, 3)), torch.ones(6))
    for checkers in (False, True):
        pattern = waves(generator, 6, 64, checkers)
        assert pattern.shape == (6, 1, 64, 64) and pattern.min() >= 0 and pattern.max() <= 1
        assert pattern.std() > 0.2  # two colours, not a blur of them


def test_procedural_textures_are_varied_and_seeded():
    textures = procedural_textures(torch.Generator().manual_seed(2), 48, 48)
    assert textures.shape == (48, 3, 48, 48) and textures.min() >= 0 and textures.max() <= 1
    spread = textures.std((2, 3)).mean(1)  # within-image variation
    assert (spread < 0.03).sum() >= 3  # flat colours (with a little grain)
    assert (spread > 0.08).sum() >= 5  # patterns between two colours
    assert textures.mean((2, 3)).std(0).min() > 0.1  # colours differ between images, in every channel
    assert torch.equal(textures, procedural_textures(torch.Generator().manual_seed(2), 48, 48))
    assert procedural_textures(torch.Generator(), 0, 16).shape == (0, 3, 16, 16)
