"""The virtual brush simulation V(X) of the paper (section V-D): trajectories -> ink.

``simulate`` draws commanded trajectories with a brush and returns one image per
stroke; ``render_points`` is the same for a batch of problems, the objective's
forward pass; ``render_jacobian`` adds the Jacobian of the image with respect to
the CGL node values, built by the chain rule through the narrow waist between
the brush and the pixels: six footprint numbers per sample (root, direction,
width, length; :mod:`torchcalli.footprint`).

Jacobian (``render_jacobian``)::

    nodes X (B, 3, N+1) --B_N--> points (B, M, 3) --brush--> marks (B, M, 6)
        --layout--> splats s (B, G = M K, 7) --windows--> density rho --scatter-->
        D (B, H*W) --> ink I = 1 - exp(-D)

1. ``ds/dX`` (B, G, 7, 3(N+1)): forward mode through the brush and the splat
   layout along the 3(N+1) unit tangents, every problem perturbed at once (they
   are independent), so the brush's time recurrence runs once, on batched
   tangents. A brush with ``footprint_tangents`` (the dynamic one) writes its
   derivative out, and :func:`torchcalli.render.splat_tangents` the layout's;
   any other brush goes through torch.func.jvp, vmapped over the tangents (the
   slow path: forward mode decomposes every multiply and add in Python).
   The waist is small: 6 footprint numbers, 7 K splat numbers per sample.
2. ``d rho / ds`` in closed form on each mark's window (a few dozen pixels per
   splat; :func:`torchcalli.render.rasterize_jacobian`).
3. ``dD/dX = sum_s d rho/ds ds/dX`` as one batched matmul per mark, scattered
   into the window's pixels, and ``dI/dX = exp(-D) dD/dX``: over the whole
   canvas, or (``compact``) only on the pixels the windows cover, the rows the
   optimiser's objective uses.

Nothing of size H*W is formed per splat; the reference (torch.func.jacfwd of the
whole composition with the dense rasteriser) is kept in the tests.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.func import jvp, vmap

from torchcalli.brush import build_brush
from torchcalli.brush.config import DynamicBrushConfig
from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError, value_checks
from torchcalli.footprint import Footprint
from torchcalli.render import (
    SplatConfig,
    as_splat_config,
    params_splats,
    rasterize_jacobian,
    render_footprint,
    splat_jacobian,
    splat_params,
    unchecked_splats,
)
from torchcalli.schedule import Schedule
from torchcalli.traj import OrderBatch

__all__ = [
    "simulate",
    "render_points",
    "render_jacobian",
    "as_brush",
    "stack_strokes",
    "next_state",
    "stroke_footprints",
]


def as_brush(brush: object = None):
    """A brush object from itself, a brush config (dataclass, DictConfig, dict) or None.

    None gives the dynamic brush with its default (calibrated) config.
    """
    if brush is None:
        return build_brush(DynamicBrushConfig())
    if callable(getattr(brush, "footprints", None)):
        return brush
    return build_brush(brush)


def _as_canvas(canvas: Canvas | None) -> Canvas:
    if canvas is None:
        return Canvas()
    if not isinstance(canvas, Canvas):
        raise TorchcalliError(f"canvas must be a torchcalli Canvas, got {type(canvas).__name__}")
    return canvas


#: Largest |x|, |y| of a trajectory, mm (a sheet of paper is far smaller).
MAX_XY_MM = 1e4
#: Largest |z|, mm: a brush presses a few mm (calibrated to about 6) and hovers
#: a few cm above the paper at most.
MAX_Z_MM = 100.0


def _check_points(points: Tensor, what: str = "points") -> None:
    if not isinstance(points, Tensor):
        raise TorchcalliError(f"{what} must be a (B, M, 3) tensor of mm, got {type(points)}")
    if points.dim() != 3 or points.shape[-1] != 3:
        raise TorchcalliError(f"{what} must have shape (B, M, 3) mm, got {tuple(points.shape)}")
    if points.shape[0] == 0 or points.shape[1] < 2:
        raise TorchcalliError(
            f"{what} need at least one stroke of at least 2 samples, got {tuple(points.shape)}"
        )
    if points.dtype not in (torch.float32, torch.float64):
        raise TorchcalliError(f"{what} must be float32 or float64 mm, got {points.dtype}")
    _check_range(points, what, "contain")


def _check_range(points: Tensor, what: str, verb: str) -> None:
    """Refuse (..., 3) mm points that are not finite or out of range (MAX_XY_MM, MAX_Z_MM)."""
    p = points.detach()
    xy, z = p[..., :2].abs(), p[..., 2].abs()
    if not bool(torch.isfinite(p).all() & (xy <= MAX_XY_MM).all() & (z <= MAX_Z_MM).all()):
        if not bool(torch.isfinite(p).all()):
            raise TorchcalliError(f"{what} {verb} NaN or infinite values")
        if not bool((xy <= MAX_XY_MM).all()):
            raise TorchcalliError(
                f"{what}: x, y must be within +-{MAX_XY_MM:g} mm, got {float(xy.max()):g}"
            )
        raise TorchcalliError(
            f"{what}: z (press depth, mm; <= 0 above the paper) must be within "
            f"+-{MAX_Z_MM:g} mm, got {float(z.max()):g}"
        )


def stack_strokes(trajectory: Tensor | Sequence[Tensor]) -> tuple[Tensor, list[int]]:
    """Check strokes and pad them to one tensor.

    Args:
        trajectory: (S, M, 3) mm, or a list of S tensors (M_s, 3) mm of any lengths
            M_s >= 2.
    Returns:
        (S, max M_s, 3) mm, each stroke padded by repeating its last sample, and the
        S lengths M_s.
    """
    if isinstance(trajectory, Tensor):
        _check_points(trajectory, "trajectory")
        return trajectory, [trajectory.shape[1]] * trajectory.shape[0]
    if not isinstance(trajectory, (list, tuple)):
        raise TorchcalliError(
            "trajectory must be a (S, M, 3) tensor of mm or a list of (M_s, 3) tensors, "
            f"got {type(trajectory).__name__}"
        )
    if not trajectory:
        raise TorchcalliError("trajectory is empty: give at least one stroke")
    for s, stroke in enumerate(trajectory):
        if not isinstance(stroke, Tensor):
            raise TorchcalliError(
                f"stroke {s} must be a (M, 3) tensor of mm, got {type(stroke).__name__}"
            )
        if stroke.dim() != 2 or stroke.shape[-1] != 3:
            raise TorchcalliError(
                f"stroke {s} must have shape (M, 3) mm, got {tuple(stroke.shape)}"
            )
        if stroke.shape[0] < 2:
            raise TorchcalliError(f"stroke {s} needs at least 2 samples, got {stroke.shape[0]}")
        if not stroke.is_floating_point():
            raise TorchcalliError(f"stroke {s} must be floating point mm, got {stroke.dtype}")
        _check_range(stroke, f"stroke {s}", "contains")  # as the tensor form
        if stroke.device != trajectory[0].device:
            raise TorchcalliError(
                f"stroke {s} is on {stroke.device}, stroke 0 on {trajectory[0].device}: "
                "put all strokes on one device"
            )
    dtype = trajectory[0].dtype
    lengths = [int(t.shape[0]) for t in trajectory]
    m = max(lengths)
    padded = [
        torch.cat((t.to(dtype), t[-1:].to(dtype).expand(m - len(t), 3))) if len(t) < m else t
        for t in trajectory
    ]
    return torch.stack([t.to(dtype) for t in padded]), lengths


def next_state(states: Tensor, length: int | None = None) -> Tensor:
    """(B, k): the brush state a stroke not dipped starts from, that of the stroke before
    (``states`` (B, M, k) of its ``footprints``) at its last real sample (``length``)."""
    return states[:, (states.shape[1] if length is None else length) - 1]


def stroke_footprints(
    points: Tensor,
    brush,
    schedule: Schedule | None = None,
    init_state: Tensor | None = None,
    lengths: Sequence[int] | None = None,
) -> tuple[Footprint, Tensor]:
    """The marks of S strokes written in order, dipping as the schedule says.

    Args:
        points: (S, M, 3) mm, the strokes in writing order.
        brush: a brush object.
        schedule: when the brush is dipped; None: before every stroke. A stroke
            not dipped starts from the previous stroke's final brush state.
        init_state: (S, 7) start states instead (only without a carrying schedule).
        lengths: S real lengths M_s <= M (padded strokes): a carried state is taken
            at the previous stroke's last real sample.
    Returns:
        Footprint with (S, M) fields and the states (S, M, 7).
    """
    if schedule is None or schedule.all_dipped:
        return brush.footprints(points, init_state)
    schedule.check_strokes(points.shape[0])
    if init_state is not None:
        raise TorchcalliError("give either init_state or a schedule that carries the brush state")
    lengths = [points.shape[1]] * points.shape[0] if lengths is None else list(lengths)
    fps, states, state = [], [], None
    for s in range(points.shape[0]):  # stroke s starts where stroke s-1 left the brush
        fp, st = brush.footprints(points[s : s + 1], None if schedule.dipped[s] else state)
        fps.append(fp)
        states.append(st)
        state = next_state(st, lengths[s])
    joined = Footprint(
        fps[0].shape,
        *(
            torch.cat([getattr(f, k) for f in fps])
            for k in ("root", "direction", "width", "length")
        ),
    )
    return joined, torch.cat(states)


def render_points(
    points: Tensor,
    brush: object = None,
    canvas: Canvas | None = None,
    init_state: Tensor | None = None,
    splat: SplatConfig | None = None,
    check: bool = True,
) -> Tensor:
    """Draw a batch of dense trajectories: the objective's V (paper eq. (17)).

    Args:
        points: (B, M, 3) mm commanded handle positions (z = press depth).
        brush: a brush, a brush config, or None (dynamic brush, default config).
        canvas: the raster (default :class:`Canvas`: 120 mm on 128 px).
        init_state: (B, 7) brush states to start from, or None (freshly dipped).
        splat: rasteriser settings (default :class:`SplatConfig`).
        check: refuse points out of range (|x|, |y| <= 10 m, |z| <= 1 m). The
            optimiser's inner loop passes False: it checked its start once, and a
            trial step far off the page is one the solver rejects, not an error.
            False also skips the brush's and the rasteriser's checks of values
            (NaN, Inf, signs; :func:`~torchcalli.errors.value_checks`), each a wait
            for the device; shapes are still checked.
    Returns:
        (B, H, W) ink in [0, 1], differentiable in ``points``.
    """
    if check:
        _check_points(points)
    brush = as_brush(brush)
    with value_checks(check):
        fp, _ = brush.footprints(points, init_state)
        return render_footprint(fp, _as_canvas(canvas), splat)


def simulate(
    trajectory: Tensor | Sequence[Tensor],
    brush: object = None,
    canvas: Canvas | None = None,
    init_state: Tensor | None = None,
    splat: SplatConfig | None = None,
    schedule: Schedule | None = None,
) -> Tensor:
    """Draw strokes with a virtual brush, one image per stroke.

    Args:
        trajectory: commanded dense trajectory, paper frame, mm: (S, M, 3), or a
            list of S tensors (M_s, 3) of different lengths.
        brush: a brush object, a brush config (SimpleBrushConfig,
            DynamicBrushConfig, or a mapping with ``kind``), or None (the dynamic
            brush with its default config).
        canvas: the raster (default :class:`Canvas`: 120 mm on 128 px).
        init_state: (S, 7) brush state at the start of each stroke, or None
            (every stroke freshly dipped). Pass ``states[:, -1]`` of a previous
            stroke from ``brush.footprints`` to write without dipping.
        splat: rasteriser settings (default :class:`SplatConfig`).
        schedule: the :class:`~torchcalli.schedule.Schedule` of the strokes: a stroke
            not dipped starts from the previous stroke's final state. None: every
            stroke freshly dipped (or ``init_state``).
    Returns:
        (S, H, W) ink in [0, 1], differentiable in the trajectory. Composite a
        character with ``1 - prod(1 - ink, dim=0)``.
    """
    points, lengths = stack_strokes(trajectory)
    brush = as_brush(brush)
    canvas = _as_canvas(canvas)
    fp, _ = stroke_footprints(points, brush, schedule, init_state, lengths)
    if min(lengths) < points.shape[1]:
        # the padding repeats the last sample after the stroke's end: the brush's
        # recurrence is causal, so real samples are unchanged; padded marks paint nothing
        valid = torch.arange(points.shape[1], device=points.device) < torch.tensor(
            lengths, device=points.device
        ).unsqueeze(1)
        width = torch.where(valid, fp.width, torch.zeros_like(fp.width))
        fp = Footprint(fp.shape, fp.root, fp.direction, width, fp.length)
    return render_footprint(fp, canvas, splat)


def _check_nodes(nodes: Tensor, batch: OrderBatch) -> None:
    if not isinstance(batch, OrderBatch):
        raise TorchcalliError(f"batch must be a torchcalli.traj.OrderBatch, got {type(batch)}")
    if not isinstance(nodes, Tensor):
        raise TorchcalliError(f"nodes must be a (B, 3, Nmax+1) tensor of mm, got {type(nodes)}")
    b, _, k = batch.matrix.shape
    if tuple(nodes.shape) != (b, 3, k):
        raise TorchcalliError(
            f"nodes must have shape (B, 3, Nmax+1) = ({b}, 3, {k}) to match the order batch, "
            f"got {tuple(nodes.shape)}"
        )
    if not nodes.is_floating_point():
        raise TorchcalliError(f"nodes must be floating point mm, got {nodes.dtype}")
    if not bool(torch.isfinite(nodes.detach()).all()):
        raise TorchcalliError("nodes contain NaN or infinite values")


def render_jacobian(
    nodes: Tensor,
    batch: OrderBatch,
    brush: object = None,
    canvas: Canvas | None = None,
    init_state: Tensor | None = None,
    splat: SplatConfig | None = None,
    check: bool = True,
    compact: bool = False,
) -> tuple[Tensor, ...]:
    """Images and their Jacobian with respect to the node values (module docstring).

    Args:
        nodes: (B, 3, Nmax+1) mm CGL node values (padded entries ignored).
        batch: the problems' :class:`~torchcalli.traj.OrderBatch` (M samples).
        brush: a brush, a brush config, or None (dynamic brush, default config).
        canvas: the raster (default :class:`Canvas`).
        init_state: (B, 7) start states, or None (freshly dipped); held constant.
        splat: rasteriser settings.
        check: refuse nodes and points out of range; False skips every check of
            values, as in :func:`render_points`.
        compact: J only on the pixels the marks' windows cover
            (:func:`~torchcalli.render.rasterize_jacobian`); it is zero elsewhere.
    Returns:
        images (B, H, W) ink, equal to ``render_points(batch.dense(nodes), ...)``,
        and J (B, H*W, 3*(Nmax+1)): d images.reshape(B, H*W) / d
        nodes.reshape(B, 3*(Nmax+1)); columns of padded nodes are zero. With
        ``compact``, J (B, R, 3*(Nmax+1)) and pixels (B, R), the index in H*W of
        each row (H*W on padding rows). None carries an autograd graph.
    """
    if check:
        _check_nodes(nodes, batch)
    brush = as_brush(brush)
    canvas = _as_canvas(canvas)
    cfg = as_splat_config(splat)
    b, _, n1 = nodes.shape
    cols = 3 * n1
    matrix = batch.matrix.to(dtype=nodes.dtype, device=nodes.device)
    nodes = nodes.detach()
    m = matrix.shape[1]

    def params(x: Tensor) -> Tensor:  # (B, 3, N+1) -> (B, G, 7) splat parameters
        fp, _ = brush.footprints(torch.einsum("bmk,bck->bmc", matrix, x), init_state)
        return splat_params(unchecked_splats(fp, cfg))

    eye = torch.eye(cols, dtype=nodes.dtype, device=nodes.device).reshape(cols, 1, 3, n1)
    with torch.no_grad(), value_checks(check):
        if check:
            _check_points(torch.einsum("bmk,bck->bmc", matrix, nodes))
        # 1.-2. d splat parameters / dX by forward mode through the brush and the
        # splat layout, all problems perturbed at once per unit tangent: by hand where
        # the brush writes its derivative out, else torch.func.jvp
        if hasattr(brush, "footprint_tangents"):
            tangents = torch.einsum("bmk,tbck->tbmc", matrix, eye.expand(cols, b, 3, n1))
            fp, dfp = brush.footprint_tangents(
                torch.einsum("bmk,bck->bmc", matrix, nodes), tangents, init_state
            )
            splats, dp = unchecked_splats(fp, cfg), splat_jacobian(fp, dfp, cfg)
        else:
            p_all, dp = vmap(lambda t: jvp(params, (nodes,), (t.expand(b, 3, n1),)))(eye)
            splats, dp = params_splats(p_all[0]), dp.permute(1, 2, 3, 0)
    per_mark = splats.amplitude.shape[1] // m
    # 3. closed-form window partials, chain rule per mark, scatter into pixels
    images, *jac = rasterize_jacobian(splats, dp, per_mark, canvas, cfg, compact=compact)
    return (images.reshape((b,) + canvas.shape), *jac)
