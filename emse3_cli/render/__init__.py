"""A built-in stereo world: photometric stereo sequences of a street loop with exact ground truth.

``config`` (RenderConfig, presets), ``path`` (the loop and the vehicle's exact poses),
``scene`` (textured planar quads, moving boxes), ``raster`` (z-buffered exact pinhole
rasterisation), ``textures`` (procedural band-limited textures), ``sequence`` (frames in memory
and the folder ``emse3 run`` reads). numpy + OpenCV only; nothing is shipped or downloaded.
"""
from .config import PRESETS, RenderConfig, preset, with_overrides
from .sequence import RenderedSequence, Renderer, render_sequence, rendered_frames

__all__ = ["PRESETS", "RenderConfig", "preset", "with_overrides", "Renderer", "RenderedSequence", "render_sequence",
           "rendered_frames"]
