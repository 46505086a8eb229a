"""Differentiable Gaussian-splat rasteriser: brush marks -> ink.

Every mark (:class:`~torchcalli.footprint.Footprint`) becomes a few anisotropic
2D Gaussians ("splats"); their densities add up over all marks of a problem and
the ink is ``1 - exp(-density)``. One module a concept, each importing only
those above it:

- :mod:`~torchcalli.render.splats`: :class:`SplatConfig`, :class:`Splats` and
  the layout that puts each splat's ink = 0.5 contour on its mark's outline;
- :mod:`~torchcalli.render.windows`: cut-off boxes, the pixel windows of splats
  and marks in a few sizes, the density on them;
- :mod:`~torchcalli.render.raster`: :func:`rasterize`, :func:`render_footprint`;
- :mod:`~torchcalli.render.jacobian`: :func:`rasterize_jacobian`, the ink's
  Jacobian in closed form.
"""

from torchcalli.render.jacobian import rasterize_jacobian
from torchcalli.render.raster import ink_from_density, rasterize, render_footprint
from torchcalli.render.splats import (
    SPLAT_PARAMS,
    SplatConfig,
    Splats,
    as_splat_config,
    footprint_splats,
    params_splats,
    splat_jacobian,
    splat_params,
    splat_tangents,
    splats_per_mark,
    unchecked_splats,
)
from torchcalli.render.windows import (
    MarkWindows,
    SplatWindows,
    cutoff_boxes,
    in_box,
    mark_windows,
    scatter_pixels,
    splat_density,
    splat_windows,
    window_density,
)

__all__ = [
    "SplatConfig",
    "Splats",
    "SplatWindows",
    "footprint_splats",
    "unchecked_splats",
    "splat_windows",
    "splats_per_mark",
    "window_density",
    "scatter_pixels",
    "rasterize",
    "cutoff_boxes",
    "in_box",
    "splat_density",
    "render_footprint",
    "SPLAT_PARAMS",
    "splat_params",
    "splat_tangents",
    "splat_jacobian",
    "params_splats",
    "MarkWindows",
    "mark_windows",
    "rasterize_jacobian",
    "ink_from_density",
    "as_splat_config",
]
