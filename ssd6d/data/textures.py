"""Procedural textures and random shapes for domain randomization of composed scenes (``ssd6d.data.compose``).

Images: torch ``(N, 3, S, S)`` float RGB in [0, 1]; alphas ``(N, 1, S, S)`` coverage in [0, 1]; pixel
centres at integer coordinates, x right, y down. Everything is batched on ``device``; all randomness is drawn
from the given CPU ``torch.Generator`` (small parameter tensors, then moved), so the same generator state gives
the same textures on any device.

A network trained on renders over photos only may learn "a photo is background"; textures that are no photo
(value noise, stripes, checkers, flat colour) and shapes filled with them, in front of and behind the
objects, make it look at the objects' own appearance and tolerate occluders.
"""

from __future__ import annotations

import math
from functools import partial

import torch
from torch import Tensor
from torch.nn.functional import interpolate

ELLIPSE, RECTANGLE, POLYGON = 0, 1, 2
POLYGON_VERTICES = 7


def _uniform(generator: torch.Generator, shape, lo: float, hi: float) -> Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=generator)


def _log_uniform(generator: torch.Generator, shape, lo: float, hi: float) -> Tensor:
    return _uniform(generator, shape, math.log(lo), math.log(hi)).exp()


def value_noise(generator: torch.Generator, n: int, size: int, device: torch.device | str = "cpu") -> Tensor:
    """(n, 1, size, size) multi-octave value noise in [0, 1]: random grids of 2, 4, ... size/2 cells upsampled
    bilinearly (bicubic is ~10x slower on a CPU) and summed, the octaves of each image weighted
    ``p^|k - k0|`` around a random scale ``k0`` (smooth blotches to fine grain), then stretched to [0, 1]."""
    cells = [2**k for k in range(1, max(2, int(math.log2(size))))]
    k0 = _uniform(generator, (n, 1), 0, len(cells) - 1)
    p = _uniform(generator, (n, 1), 0.3, 0.7)
    weights = (p ** (torch.arange(len(cells))[None] - k0).abs()).to(device)  # (n, octaves)
    noise = torch.zeros(n, 1, size, size, device=device)
    for k, c in enumerate(cells):
        grid = torch.rand(n, 1, c + 1, c + 1, generator=generator).to(device)
        noise += weights[:, k, None, None, None] * interpolate(grid, (size, size), mode="bilinear", align_corners=True)
    lo, hi = noise.amin((1, 2, 3), keepdim=True), noise.amax((1, 2, 3), keepdim=True)
    return (noise - lo) / (hi - lo).clamp(min=1e-6)


def waves(generator: torch.Generator, n: int, size: int, checkers: bool,
          device: torch.device | str = "cpu") -> Tensor:
    """(n, 1, size, size) soft stripes (or checkers, the product of two perpendicular stripes) in [0, 1] at a
    random angle, frequency (2 to 24 cycles per side) and edge width (a pixel to sinusoidal): the edge is at
    least a pixel wide, so a fine pattern is not aliased."""
    angle = _uniform(generator, (n, 1, 1), 0, math.pi).to(device)
    freq = _log_uniform(generator, (n, 1, 1), 2, 24).to(device)
    phase = _uniform(generator, (n, 2, 1, 1), 0, 2 * math.pi).to(device)
    width = 1 + (size / (2 * freq) - 1) * torch.rand(n, 1, 1, generator=generator).to(device)
    yy, xx = torch.meshgrid(torch.arange(size, device=device) / size, torch.arange(size, device=device) / size,
                            indexing="ij")
    s = torch.sin(2 * math.pi * freq * (xx * angle.cos() + yy * angle.sin()) + phase[:, 0])
    if checkers:
        s = s * torch.sin(2 * math.pi * freq * (yy * angle.cos() - xx * angle.sin()) + phase[:, 1])
    sharpness = 4 * size / (2 * math.pi * freq * width)  # sigmoid(k s) rises over ~width pixels at s = 0
    return torch.sigmoid(sharpness * s)[:, None]


def procedural_textures(generator: torch.Generator, n: int, size: int, device: torch.device | str = "cpu") -> Tensor:
    """(n, 3, size, size) random textures in [0, 1]: a pattern (value noise, stripes, checkers or none =
    flat, a quarter each) mapped between two random colours, plus a little fine grain."""
    kind = torch.randint(4, (n,), generator=generator)
    pattern = torch.zeros(n, 1, size, size, device=device)
    for k, make in enumerate((value_noise, partial(waves, checkers=False), partial(waves, checkers=True))):
        rows = (kind == k).nonzero()[:, 0]  # each pattern only for its own rows
        if len(rows):
            pattern[rows.to(device)] = make(generator, len(rows), size, device=device)
    c0, c1 = (torch.rand(n, 3, 1, 1, generator=generator).to(device) for _ in range(2))
    cells = max(2, size // 2)
    grain = interpolate(torch.rand(n, 1, cells, cells, generator=generator).to(device), (size, size),
                        mode="bilinear", align_corners=False) - 0.5
    amplitude = _uniform(generator, (n, 1, 1, 1), 0, 0.2).to(device)
    return (c0 + (c1 - c0) * pattern + amplitude * grain).clamp(0, 1)


def shape_alphas(kind: Tensor, centre: Tensor, half_size: Tensor, angle: Tensor, radii: Tensor, size: int) -> Tensor:
    """(n, 1, size, size) anti-aliased coverage of shapes: ``kind`` (n,) ELLIPSE (semi-axes ``half_size``
    (n, 2) pixels), RECTANGLE (half sides ``half_size``), both turned by ``angle`` (n,) radians, or POLYGON (a
    star-shaped polygon with vertices at ``radii`` (n, P) pixels from ``centre`` at angles ``angle + 2 pi i /
    P``) centred at ``centre`` (n, 2) pixels. Coverage is 0.5 + the (approximate) signed distance to the
    outline in pixels, clamped: a one-pixel soft edge."""
    n, device = len(kind), centre.device
    yy, xx = torch.meshgrid(torch.arange(size, device=device, dtype=torch.float32),
                            torch.arange(size, device=device, dtype=torch.float32), indexing="ij")
    distance = torch.empty(n, size, size, device=device)
    for shape in (ELLIPSE, RECTANGLE, POLYGON):  # each row computes only its own kind's distance
        rows = (kind == shape).nonzero()[:, 0]
        if len(rows) == 0:
            continue
        dx, dy = xx - centre[rows, 0, None, None], yy - centre[rows, 1, None, None]
        cos, sin = angle[rows].cos()[:, None, None], angle[rows].sin()[:, None, None]
        u, v = dx * cos + dy * sin, dy * cos - dx * sin  # in the shape's frame
        a, b = half_size[rows, 0, None, None], half_size[rows, 1, None, None]
        if shape == ELLIPSE:  # f = (u/a)^2 + (v/b)^2 - 1, distance ~ -f / |grad f| near the outline
            f = (u / a) ** 2 + (v / b) ** 2 - 1
            distance[rows] = -f / (2 * torch.sqrt((u / a**2) ** 2 + (v / b**2) ** 2)).clamp(min=1e-6)
        elif shape == RECTANGLE:
            distance[rows] = torch.minimum(a - u.abs(), b - v.abs())
        else:  # the radius of the edge between vertices i, i+1 (angles step apart) in the pixel's direction,
            # r = r_i r_i+1 sin(step) / (r_i sin(t) + r_i+1 sin(step - t)), t the angle past vertex i
            P = radii.shape[1]
            step = 2 * math.pi / P
            phi = torch.atan2(v, u) % (2 * math.pi)
            i = (phi / step).floor().long().clamp(max=P - 1)
            t = phi - i * step
            r0 = radii[rows].gather(1, i.flatten(1)).view_as(phi)
            r1 = radii[rows].gather(1, ((i + 1) % P).flatten(1)).view_as(phi)
            edge = r0 * r1 * math.sin(step) / (r0 * torch.sin(t) + r1 * torch.sin(step - t))
            distance[rows] = edge - torch.sqrt(u**2 + v**2)
    return (0.5 + distance).clamp(0, 1)[:, None]


def random_shape_alphas(generator: torch.Generator, n: int, size: int, extent: tuple[float, float],
                        device: torch.device | str = "cpu") -> Tensor:
    """(n, 1, size, size) coverage of random ellipses, rotated rectangles and star-shaped polygons (a third
    each), centred anywhere in the image, each within a circle whose diameter is a random fraction in
    ``extent`` of the side."""
    kind = torch.randint(3, (n,), generator=generator)
    centre = _uniform(generator, (n, 2), 0, size - 1)
    half = _uniform(generator, (n,), *extent) * size / 2
    aspect = _uniform(generator, (n,), 0.3, 1.0)
    half_size = torch.stack([half, half * aspect], -1)
    half_size[kind == RECTANGLE] /= (1 + aspect[kind == RECTANGLE, None] ** 2).sqrt()  # its half-diagonal: half
    angle = _uniform(generator, (n,), 0, 2 * math.pi)
    radii = half[:, None] * _uniform(generator, (n, POLYGON_VERTICES), 0.35, 1.0)
    return shape_alphas(*(x.to(device) for x in (kind, centre, half_size, angle, radii)), size)
