"""Charts of the gap: missing and extra ink per stroke, and each stroke's width profile.

Both draw what :func:`torchcalli.sim2real.gap.gap` returned with matplotlib, on
a :class:`~matplotlib.figure.Figure` of their own rendered by the Agg canvas
(never pyplot's global state). The ``*_figure`` functions return that figure (to
save as a vector file, or to read its labels); the ``*_chart`` functions return
its pixels, (H, W, 3) uint8 BGR as ``cv2.imwrite`` takes them, of the size the
arguments say. Strokes are numbered from 1, as in the report's tables.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from torchcalli.errors import TorchcalliError

if TYPE_CHECKING:  # matplotlib is imported where a chart is drawn: it takes half a second
    from matplotlib.figure import Figure

__all__ = ["stroke_error_figure", "stroke_error_chart", "width_figure", "width_chart"]

# the overlay's colours (torchcalli.imaging.overlay, BGR (0, 0, 220) and (0, 170, 0)), as RGB
_RED, _GREEN, _BLUE = (220 / 255, 0.0, 0.0), (0.0, 170 / 255, 0.0), (0.0, 120 / 255, 200 / 255)
_DPI = 100
#: Text size, points: 10 px at _DPI, the smallest that stays legible on a 240 px panel.
_PT = 7.5
#: Width of the stroke error chart per stroke, and its least width, pixels.
_GROUP_PX, _MIN_WIDTH_PX = 44, 260
#: Height of the width chart's header (title and legend), pixels.
_HEADER_PX = 24


def _check_gap(gap_dict: object) -> list[dict]:
    if not isinstance(gap_dict, dict) or not isinstance(gap_dict.get("strokes"), list):
        raise TorchcalliError("expected the dict returned by gap() (with a 'strokes' list)")
    return gap_dict["strokes"]


def _number(row: dict, i: int) -> int:
    """The stroke's number as the tables print it: its index from 1."""
    return int(row.get("index", i)) + 1


def _figure(width: int, height: int) -> Figure:
    """A white figure of width x height pixels on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # Agg truncates the size in pixels (29 / 100 * 100 = 28.999...): half a pixel more
    # makes it exact
    fig = Figure(figsize=((width + 0.5) / _DPI, (height + 0.5) / _DPI), dpi=_DPI)
    fig.set_facecolor("white")
    FigureCanvasAgg(fig)
    return fig


def _style(ax) -> None:
    ax.tick_params(labelsize=_PT, length=2.5, pad=1.5)
    ax.spines[["top", "right"]].set_visible(False)
    ax.grid(axis="y", color="0.88", linewidth=0.6)
    ax.set_axisbelow(True)


def _legend(owner, handles: list, **placement) -> None:
    """A legend in one row without a frame, on an axes or a figure, where ``placement`` says."""
    owner.legend(
        handles=handles,
        ncol=len(handles),
        fontsize=_PT,
        frameon=False,
        handlelength=1.2,
        handletextpad=0.4,
        columnspacing=0.8,
        **placement,
    )


def _ticks(n: int):
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(nbins=n, steps=[1, 2, 2.5, 5, 10])


def _patch(color, label: str):
    from matplotlib.patches import Patch

    return Patch(color=color, label=label)


def _line(color, linewidth: float, label: str):
    from matplotlib.lines import Line2D

    return Line2D([], [], color=color, linewidth=linewidth, label=label)


def _pixels(fig: Figure) -> np.ndarray:
    """The drawn figure as (H, W, 3) uint8 BGR."""
    fig.canvas.draw()
    return cv2.cvtColor(np.asarray(fig.canvas.buffer_rgba()), cv2.COLOR_RGBA2BGR)


def stroke_error_figure(gap_dict: dict, height: int = 320) -> Figure:
    """The figure of :func:`stroke_error_chart`; x tick labels are the stroke numbers from 1."""
    strokes = _check_gap(gap_dict)
    if isinstance(height, bool) or not isinstance(height, int) or height < 160:
        raise TorchcalliError(f"height must be a whole number >= 160 pixels, got {height!r}")
    n = max(1, len(strokes))
    fig = _figure(max(72 + n * _GROUP_PX, _MIN_WIDTH_PX), height)
    fig.set_layout_engine("constrained", w_pad=0.04, h_pad=0.04)
    ax = fig.add_subplot()
    x = np.arange(len(strokes))
    missing = [r["missing_mm2"] for r in strokes]
    extra = [r["extra_mm2"] for r in strokes]
    ax.bar(x - 0.2, missing, 0.38, color=_RED)
    ax.bar(x + 0.2, extra, 0.38, color=_GREEN)
    ax.set_xticks(x, [str(_number(r, i)) for i, r in enumerate(strokes)])
    ax.set_xlim(-0.6, n - 0.4)
    top = max(missing + extra + [0.0])
    ax.set_ylim(0.0, 1.1 * top if top > 0 else 1.0)
    ax.yaxis.set_major_locator(_ticks(5))
    _style(ax)
    ax.set_xlabel("stroke", fontsize=_PT, labelpad=1)
    ax.set_ylabel("ink, mm²", fontsize=_PT, labelpad=2)
    ax.set_title("ink per stroke", fontsize=_PT + 0.5, loc="left", pad=3)
    handles = [_patch(_RED, "missing"), _patch(_GREEN, "extra")]
    _legend(ax, handles, loc="lower right", bbox_to_anchor=(1.0, 1.0), borderaxespad=0.1)
    return fig


def stroke_error_chart(gap_dict: dict, height: int = 320) -> np.ndarray:
    """Bar chart of missing (red) and extra (green) ink per stroke, mm^2: (height, W, 3) uint8 BGR.

    Strokes are numbered from 1 along the x axis; W is 44 pixels a stroke plus
    the axis, at least 260.

    Args:
        gap_dict: what :func:`torchcalli.sim2real.gap.gap` returned.
        height: picture height in pixels (>= 160).
    """
    return _pixels(stroke_error_figure(gap_dict, height))


def width_figure(gap_dict: dict, panel: tuple[int, int] = (240, 140)) -> Figure:
    """The figure of :func:`width_chart`: one axes a stroke, titled ``stroke k`` from 1."""
    strokes = _check_gap(gap_dict)
    pw, ph = panel
    if pw < 120 or ph < 80:
        raise TorchcalliError(f"panel must be at least (120, 80) pixels, got {panel!r}")
    cols = min(4, max(1, len(strokes)))
    rows = max(1, math.ceil(len(strokes) / cols))
    width, height = cols * pw, rows * ph + _HEADER_PX
    fig = _figure(width, height)
    title = "ink width along each stroke" if cols > 1 else "ink width"  # beside the legend
    fig.text(4 / width, 1 - 4 / height, title, fontsize=_PT + 0.5, va="top")
    wmax = max(
        [w for r in strokes for w in r["width"]["simulated_mm"] + r["width"]["observed_mm"]]
        + [1e-9]
    )
    # each panel's axes in pixels: room on the left for the width ticks, above for its
    # title, below for the arc-length ticks and label
    left, right, top, bottom = 34, 8, 16, 30
    for i, r in enumerate(strokes):
        ox, oy = (i % cols) * pw, _HEADER_PX + (i // cols) * ph
        ax = fig.add_axes(
            (
                (ox + left) / width,
                1 - (oy + ph - bottom) / height,
                (pw - left - right) / width,
                (ph - top - bottom) / height,
            )
        )
        arc = np.asarray(r["width"]["arc_mm"])
        length = max(r.get("length_mm", float(arc[-1]) if len(arc) else 1.0), 1e-9)
        # the simulation drawn thinner over the observation: where they agree, both show
        for key, color, lw in (("observed_mm", _GREEN, 2.6), ("simulated_mm", _BLUE, 1.0)):
            w = np.asarray(r["width"][key])
            if len(w) >= 2:
                ax.plot(arc, w, color=color, linewidth=lw)
        ax.set_xlim(0.0, length)
        ax.set_ylim(0.0, 1.05 * wmax)
        ax.xaxis.set_major_locator(_ticks(max(2, (pw - left - right) // 40)))  # 40 px a tick
        ax.yaxis.set_major_locator(_ticks(max(1, (ph - top - bottom) // 30)))
        _style(ax)
        ratio = r["width"]["ratio_mean"]
        title = f"stroke {_number(r, i)}" + (f"   obs/sim {ratio:.2f}" if ratio else "")
        ax.set_title(title, fontsize=_PT, loc="left", pad=2)
        ax.set_xlabel("arc length, mm", fontsize=_PT, labelpad=1)
        if i % cols == 0:
            ax.set_ylabel("width, mm", fontsize=_PT, labelpad=1)
    handles = [_line(_BLUE, 1.0, "simulated"), _line(_GREEN, 2.6, "observed")]
    corner = (1 - 2 / width, 1 - 1 / height)
    _legend(fig, handles, loc="upper right", bbox_to_anchor=corner, borderaxespad=0.0)
    return fig


def width_chart(gap_dict: dict, panel: tuple[int, int] = (240, 140)) -> np.ndarray:
    """Width profiles, simulated (blue) and observed (green) ink width against arc length.

    One panel per stroke, four to a row, titled ``stroke k`` (from 1) with the
    mean observed / simulated width ratio; the panels share the width axis, mm:
    (24 + rows * panel height, min(4, S) * panel width, 3) uint8 BGR.

    Args:
        gap_dict: what :func:`torchcalli.sim2real.gap.gap` returned.
        panel: (width, height) of a stroke's panel in pixels.
    """
    return _pixels(width_figure(gap_dict, panel))
