"""Rendering: the only place that imports pyrender / OpenGL (lazily, on the first Renderer)."""

from ssd6d.render.lights import LightSpec, random_light
from ssd6d.render.overlay import overlay_masks
from ssd6d.render.renderer import Renderer, RenderResult

__all__ = ["LightSpec", "RenderResult", "Renderer", "overlay_masks", "random_light"]
