"""Scene lighting for the renderer (``ssd6d.render.renderer``): what a light is (``LightSpec``) and the random
lights of synthetic data (``random_light``). Directions are in the OpenCV camera frame (x right, y down,
z forward); the renderer turns them into pyrender's lights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_EXTRA_LIGHTS = 3  # directional lights beyond the first that a Renderer holds


@dataclass(frozen=True)
class LightSpec:
    """Scene lighting: grey ambient light plus one directional light (and up to ``MAX_EXTRA_LIGHTS`` more),
    and the surfaces' glossiness.

    ambient: ambient intensity (>= 0) added to every surface.
    direction: (3,) direction the light travels, in the OpenCV camera frame ((0, 0, 1) = from the camera
        into the scene); normalised on use.
    intensity: directional light intensity (>= 0); about 3 renders a frontal surface near its own colour.
    color: (3,) RGB colour of the directional light in [0, 1].
    extra: further directional lights, each ``(direction, intensity, color)`` as above.
    metallic, roughness: PBR material factors in [0, 1] for every mesh; None = each mesh's own (pyrender
        gives vertex-coloured meshes 0.2 and 0.8: matte; lower roughness and higher metallic give
        highlights, as on glossy plastic).
    """

    ambient: float = 0.3
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    intensity: float = 3.0
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    extra: tuple[tuple[tuple[float, float, float], float, tuple[float, float, float]], ...] = ()
    metallic: float | None = None
    roughness: float | None = None

    def __post_init__(self):
        direction = np.asarray(self.direction, dtype=float)
        if direction.shape != (3,) or not np.linalg.norm(direction) > 0:
            raise ValueError(f"LightSpec.direction must be a non-zero 3-vector, got {self.direction}")
        if self.ambient < 0 or self.intensity < 0:
            raise ValueError(
                f"LightSpec ambient and intensity must be >= 0, got {self.ambient}, {self.intensity}"
            )
        if np.shape(self.color) != (3,):
            raise ValueError(f"LightSpec.color must be an RGB triple, got {self.color}")
        if len(self.extra) > MAX_EXTRA_LIGHTS:
            raise ValueError(f"LightSpec holds at most {MAX_EXTRA_LIGHTS} extra lights, got {len(self.extra)}")
        for direction, intensity, color in self.extra:
            LightSpec(direction=direction, intensity=intensity, color=color)  # the same checks
        if any(f is not None and not 0 <= f <= 1 for f in (self.metallic, self.roughness)):
            raise ValueError(f"LightSpec metallic and roughness must be in [0, 1], got {self.metallic}, "
                             f"{self.roughness}")


def random_light(rng: np.random.Generator, max_lights: int = 1, material_jitter: bool = False) -> LightSpec:
    """A random light for synthetic data: ambient in [0.1, 0.6], a directional light from the camera's
    side (within ~70 degrees of the viewing axis) with intensity in [1, 6] and a slightly tinted colour.

    ``max_lights > 1``: a random number of lights in 1..max_lights (their intensities shared out), the
    extra ones from any direction in front of the object and more strongly tinted. ``material_jitter``:
    random metallic [0, 0.5] and roughness [0.3, 1] (highlights of varying size and strength). The first
    draws are those of the single-light default, so its sequence stays what it was."""
    if not 1 <= max_lights <= MAX_EXTRA_LIGHTS + 1:
        raise ValueError(f"max_lights must be in 1..{MAX_EXTRA_LIGHTS + 1}, got {max_lights}")

    def direction_within(max_deg: float) -> tuple[float, ...]:
        d = rng.normal(size=3)
        d[2] = 0.0
        d = d / max(np.linalg.norm(d), 1e-9) * np.tan(np.radians(rng.uniform(0.0, max_deg)))
        d[2] = 1.0  # travels into the scene
        return tuple(float(v) for v in d / np.linalg.norm(d))

    direction = direction_within(70.0)
    ambient, intensity = float(rng.uniform(0.1, 0.6)), float(rng.uniform(1.0, 6.0))
    color = tuple(float(v) for v in rng.uniform(0.85, 1.0, size=3))
    count = int(rng.integers(1, max_lights + 1)) if max_lights > 1 else 1
    extra = tuple((direction_within(85.0), intensity / count, tuple(float(v) for v in rng.uniform(0.6, 1.0, 3)))
                  for _ in range(count - 1))
    material = {}
    if material_jitter:
        material = {"metallic": float(rng.uniform(0.0, 0.5)), "roughness": float(rng.uniform(0.3, 1.0))}
    return LightSpec(ambient=ambient, direction=direction, intensity=intensity / count, color=color, extra=extra,
                     **material)
