"""Families of effects for the blind validation, written apart from the twin and the catalog.

Each form is one way a real writing could differ from the model: a lag of the
arm, ink running dry, ink bleeding, a misplaced sheet, a crooked scan, another
brush, or something no catalog effect describes. A form changes the commanded
path, the brush's marks, the strokes or the ink on the page; the page is then
scanned with mild noise. Nothing here imports ``torchcalli.twin`` or
``torchcalli.effects``: a form is a user's guess at an effect, not the
catalog's own physics, so a diagnosis that names it has generalised.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import Footprint
from torchcalli.imaging import composite
from torchcalli.render import SplatConfig, render_footprint
from torchcalli.schedule import Schedule, sample_times
from torchcalli.simulate import simulate, stroke_footprints

__all__ = ["FAMILIES", "FORMS", "Form", "World", "scan", "write"]

#: family -> the catalog effects that explain it (None: outside the catalog).
FAMILIES = {
    "lag": ("tracking_lag", "path_lag"),
    "ink": ("ink_depletion",),
    "bleed": ("paper_bleed",),
    "placement": ("height_offset",),
    "registration": ("registration",),
    "brush": ("width_scale", "brush_response"),
    "outside": None,
    "none": ("none",),
}
#: Height the arm descends from onto a stroke and lifts to after it, mm.
HOVER_MM = 5.0
#: Time step of the lag forms' integration, s.
STEP_S = 0.002
#: Pieces a stroke is cut into to lighten its ink along its length.
PIECES = 24


@dataclass(frozen=True)
class World:
    """How the model writes a character, which a form then changes.

    Attributes:
        trajectory: (S, M, 3) mm, the commanded strokes (z = press depth).
        schedule: dips and writing speed.
        brush: the run's brush object.
        canvas: the raster of the page.
        splat: rasteriser settings.
        lift_speed_mm_s: the arm's speed onto the paper and off it.
    """

    trajectory: Tensor
    schedule: Schedule
    brush: object
    canvas: Canvas
    splat: SplatConfig | None = None
    lift_speed_mm_s: float = 10.0


@dataclass(frozen=True)
class Form:
    """One form of an effect. ``strength(rng)`` draws its parameters (plain JSON);
    ``write(world, strength, rng)`` returns the (H, W) ink on the page."""

    name: str
    family: str
    strength: Callable[[np.random.Generator], dict]
    write: Callable[[World, dict, np.random.Generator], np.ndarray]


def _sign(rng: np.random.Generator) -> float:
    return float(rng.choice([-1.0, 1.0]))


def _union(strokes: Tensor) -> np.ndarray:
    """(S, H, W) stroke ink -> (H, W) the page's."""
    return composite(strokes).numpy()


def _strokes_ink(world: World, strokes, schedule: Schedule | None = None) -> np.ndarray:
    """The page of strokes (S, M, 3) or a list of (M_s, 3), dipped as ``schedule`` says."""
    with torch.no_grad():
        ink = simulate(strokes, world.brush, world.canvas, splat=world.splat, schedule=schedule)
    return _union(ink)


def _marks(world: World) -> Footprint:
    with torch.no_grad():
        return stroke_footprints(world.trajectory, world.brush, world.schedule)[0]


def _marks_ink(world: World, fp: Footprint) -> np.ndarray:
    with torch.no_grad():
        return _union(render_footprint(fp, world.canvas, world.splat))


def _along(world: World) -> tuple[Tensor, Tensor, Tensor]:
    """Per sample (S, M): the xy arc length (mm), the time (s) and the area inked
    (mm^2), each from the stroke's start (a dip refills the brush)."""
    pts = world.trajectory
    step = (pts[:, 1:, :2] - pts[:, :-1, :2]).norm(dim=-1)
    zero = torch.zeros_like(step[:, :1])
    arc = torch.cat((zero, step.cumsum(1)), dim=1)
    t = sample_times(pts, world.schedule.write_speed_mm_s)
    width = _marks(world).width.clamp_min(0)
    area = torch.cat((zero, (width[:, 1:] * step).cumsum(1)), dim=1)
    return arc, t, area


# -- lag: the arm follows the command through a filter --------------------------------


def _lagged(world: World, s: dict) -> list[Tensor]:
    """Each stroke's executed path: the command with its descent and lift, filtered.

    ``order`` 1 (a first-order lag of time constant tau per axis) or 2 (critically
    damped, natural period tau), or ``delay`` (a pure delay of the xy path); the
    height filtered too when ``height``; the filter at rest on the stroke's first
    point (``start: rest``) or run through the descent from the hover height.
    """
    out = []
    speed, lift = world.schedule.write_speed_mm_s, world.lift_speed_mm_s
    for pts in world.trajectory.double().numpy():
        t = sample_times(torch.from_numpy(pts), speed).numpy()
        hover = HOVER_MM / lift
        top0 = pts[0] - [0.0, 0.0, pts[0, 2] + HOVER_MM]
        top1 = pts[-1] - [0.0, 0.0, pts[-1, 2] + HOVER_MM]
        knots_t = np.concatenate(([0.0], hover + t, [hover + t[-1] + hover + (pts[-1, 2]) / lift]))
        knots = np.concatenate((top0[None], pts, top1[None]))
        grid = np.arange(0.0, knots_t[-1] + STEP_S, STEP_S)
        u = np.stack([np.interp(grid, knots_t, knots[:, a]) for a in range(3)], 1)
        start = 0 if s["start"] == "carried" else int(round(hover / STEP_S))
        y = u.copy()
        if "delay" in s:
            shift = int(round(s["delay"] / STEP_S))
            lagged = np.concatenate((np.repeat(u[start : start + 1], shift, 0), u[start:]))
            y[start:, :2] = lagged[: len(u) - start, :2]
        else:
            tau = np.array([s["tau_x"], s["tau_y"], s["tau_x"] if s["height"] else 0.0])
            pos, vel = u[start].copy(), np.zeros(3)
            on = tau > 0
            for k in range(start, len(u)):
                if s["order"] == 1:
                    a = np.where(on, 1.0 - np.exp(-STEP_S / np.where(on, tau, 1.0)), 1.0)
                    pos = pos + a * (u[k] - pos)
                else:  # x'' = w^2 (u - x) - 2 w x', semi-implicit Euler
                    w = np.where(on, 2 * math.pi / np.where(on, tau, 1.0), 0.0)
                    vel = vel + STEP_S * (w**2 * (u[k] - pos) - 2 * w * vel)
                    pos = np.where(on, pos + STEP_S * vel, u[k])
                y[k] = pos
        # sampled as the command is (the stroke's times), and every 20 ms of the
        # descent and lift where the filtered tip may still touch the paper
        extra0 = np.arange(0.0, hover, 0.02) if s["start"] == "carried" else np.zeros(0)
        extra1 = hover + t[-1] + np.arange(0.02, knots_t[-1] - hover - t[-1], 0.02)
        times = np.concatenate((extra0, hover + t, extra1))
        path = np.stack([np.interp(times, grid, y[:, a]) for a in range(3)], 1)
        out.append(torch.from_numpy(path).to(world.trajectory.dtype))
    return out


def _lag_strength(order: int, axes: str, height: bool, start: str):
    def draw(rng):
        tau = float(rng.uniform(0.06, 0.18) if order == 1 else rng.uniform(0.15, 0.4))
        other = tau * float(rng.uniform(0.5, 1.0)) if axes == "axes" else tau
        return {"order": order, "tau_x": tau, "tau_y": other, "height": height, "start": start}

    return draw


def _lag_write(world, s, rng):
    return _strokes_ink(world, _lagged(world, s))


# -- ink: the brush runs dry along a stroke, refilled at each dip ----------------------


def _lightened(world: World, fp: Footprint, lightness: Tensor) -> np.ndarray:
    """Marks whose ink is ``lightness`` (S, M) in [0, 1] of solid: each stroke cut into
    pieces of about equal lightness, drawn apart, the darkest piece at each pixel."""
    s, m = fp.width.shape
    size = math.ceil(m / PIECES)
    pieces, levels = [], []
    for k in range(0, m - 1, size):
        sl = slice(k, min(k + size + 1, m))
        pieces.append([getattr(fp, f)[:, sl] for f in ("root", "direction", "width", "length")])
        levels.append(lightness[:, sl].mean(1))
    page = np.zeros(world.canvas.shape)
    for (root, direction, width, length), level in zip(pieces, levels, strict=True):
        with torch.no_grad():
            ink = render_footprint(
                Footprint(fp.shape, root, direction, width, length), world.canvas, world.splat
            )
        page = np.maximum(page, (ink * level[:, None, None]).amax(0).numpy())
    return page


def _ink_strength(driver: str, way: str, curve: str):
    def draw(rng):
        # the share lost after a long stroke's worth of use (span): a fifth to two fifths
        return {
            "driver": driver,
            "way": way,
            "curve": curve,
            "end_loss": float(rng.uniform(0.2, 0.4)),
            "span": {"length": 80.0, "time": 4.0, "area": 400.0}[driver],
        }

    return draw


def _ink_write(world, s, rng):
    arc, t, area = _along(world)
    use = {"length": arc, "time": t, "area": area}[s["driver"]] / s["span"]
    use = use if s["curve"] == "linear" else use**2
    keep = (1.0 - s["end_loss"] * use).clamp(0.05, 1.0)
    fp = _marks(world)
    if s["way"] == "narrowing":
        return _marks_ink(
            world, Footprint(fp.shape, fp.root, fp.direction, fp.width * keep, fp.length)
        )
    return _lightened(world, fp, keep)


# -- bleed: ink spreads into the paper ------------------------------------------------


def _disk(radius_px: float) -> np.ndarray:
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _bleed_write(world, s, rng):
    px = world.canvas.mm_per_px
    if s["form"] == "dwell":  # each mark widened by the time the brush spent near it
        pts = world.trajectory
        t = sample_times(pts, world.schedule.write_speed_mm_s)
        dt = torch.cat((t[:, 1:] - t[:, :-1], torch.zeros_like(t[:, :1])), dim=1)
        near = torch.exp(-0.5 * torch.cdist(pts[..., :2], pts[..., :2]) ** 2)  # 1 mm
        dwell = (near * dt[:, None, :]).sum(-1)  # (S, M) s
        fp = _marks(world)
        grow = 2 * s["mm_per_sqrt_s"] * dwell.sqrt() * (fp.width > 0)
        return _marks_ink(
            world, Footprint(fp.shape, fp.root, fp.direction, fp.width + grow, fp.length)
        )
    ink = _marks_ink(world, _marks(world))
    if s["form"] == "dilation":
        return cv2.dilate(ink, _disk(s["radius_mm"] / px))
    blurred = cv2.GaussianBlur(ink, (0, 0), s["sigma_mm"] / px)
    return np.clip((blurred - s["threshold"]) / 0.2 + 0.5, 0.0, 1.0)


def _bleed_strength(form: str):
    def draw(rng):
        if form == "dwell":
            return {"form": form, "mm_per_sqrt_s": float(rng.uniform(0.25, 0.6))}
        if form == "dilation":
            return {"form": form, "radius_mm": float(rng.uniform(0.5, 1.0))}
        return {
            "form": form,
            "sigma_mm": float(rng.uniform(0.4, 0.9)),
            "threshold": float(rng.uniform(0.2, 0.35)),
        }

    return draw


# -- placement: the sheet is not where the program believes - -------------------------


def _sheet_write(world, s, rng):
    c = world.canvas.size_mm / 2
    x, y, z = world.trajectory.unbind(-1)
    dz = s.get("offset_mm", 0.0) + s.get("tilt_mm_per_100mm", 0.0) * (x - c) / 100
    dz = dz + s.get("bend_mm", 0.0) * ((y - c) / c) ** 2  # a cylinder: the sheet bowed
    return _strokes_ink(world, torch.stack((x, y, z + dz), -1), world.schedule)


def _sheet_strength(form: str):
    def draw(rng):
        if form == "offset":
            return {"offset_mm": _sign(rng) * float(rng.uniform(0.5, 1.2))}
        if form == "tilt":
            return {
                "offset_mm": _sign(rng) * float(rng.uniform(0.0, 0.4)),
                "tilt_mm_per_100mm": _sign(rng) * float(rng.uniform(1.0, 2.0)),
            }
        return {"bend_mm": _sign(rng) * float(rng.uniform(0.8, 1.6))}

    return draw


# -- registration: the scan is misplaced ---------------------------------------------


def _warp(ink: np.ndarray, a: np.ndarray, shift_mm, mm_per_px: float) -> np.ndarray:
    """The page under q = c + A (p - c) + t, in pixels about the box centre."""
    n = ink.shape[0]
    c = np.array([(n - 1) / 2, (n - 1) / 2])
    t = c - a @ c + np.asarray(shift_mm) / mm_per_px
    m = np.hstack((a, t[:, None])).astype(np.float64)
    return cv2.warpAffine(ink, m, (n, n), flags=cv2.INTER_LINEAR, borderValue=0.0)


def _scan_write(world, s, rng):
    ink = _marks_ink(world, _marks(world))
    r = math.radians(s.get("rotation_deg", 0.0))
    rot = np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])
    stretch = np.array([[s.get("scale_x", 1.0), s.get("shear", 0.0)], [0.0, s.get("scale_y", 1.0)]])
    return _warp(ink, rot @ stretch, s.get("shift_mm", [0.0, 0.0]), world.canvas.mm_per_px)


def _scan_strength(form: str):
    def draw(rng):
        if form == "scaled":
            k = 1.0 + _sign(rng) * float(rng.uniform(0.02, 0.05))
            return {"scale_x": k, "scale_y": k}
        k = 1.0 + _sign(rng) * float(rng.uniform(0.01, 0.02))
        s = {
            "shift_mm": [_sign(rng) * float(rng.uniform(0.6, 2.0)) for _ in range(2)],
            "rotation_deg": _sign(rng) * float(rng.uniform(0.8, 2.0)),
            "scale_x": k,
            "scale_y": k,
        }
        if form == "affine":
            s["scale_y"] = k * (1.0 + _sign(rng) * float(rng.uniform(0.01, 0.03)))
            s["shear"] = _sign(rng) * float(rng.uniform(0.01, 0.03))
        return s

    return draw


# -- brush: another brush than the calibrated one ------------------------------------


def _brush_write(world, s, rng):
    fp = _marks(world)
    if "delay_mm" in s:  # the marks' size follows the press delay_mm of travel late
        arc = _along(world)[0]
        width, length = fp.width.clone(), fp.length.clone()
        for i in range(width.shape[0]):
            a = arc[i].numpy()
            back = np.clip(a - s["delay_mm"], 0.0, None)
            width[i] = torch.from_numpy(np.interp(back, a, fp.width[i].numpy()))
            length[i] = torch.from_numpy(np.interp(back, a, fp.length[i].numpy()))
        width = torch.where(fp.width > 0, width, torch.zeros_like(width))
        return _marks_ink(world, Footprint(fp.shape, fp.root, fp.direction, width, length))
    k = s["width_factor"]
    return _marks_ink(
        world, Footprint(fp.shape, fp.root, fp.direction, fp.width * k, fp.length * k)
    )


def _brush_strength(form: str):
    def draw(rng):
        if form == "slower":
            return {"delay_mm": float(rng.uniform(2.0, 5.0))}
        low, high = (1.08, 1.2) if form == "wider" else (0.8, 0.92)
        return {"width_factor": float(rng.uniform(low, high))}

    return draw


# -- outside the catalog ---------------------------------------------------------------


def _outside_write(world, s, rng):
    pts = world.trajectory
    if s["form"] == "wobble":  # a lateral oscillation along the path
        d = torch.gradient(pts[..., :2], dim=1)[0]
        normal = torch.stack((-d[..., 1], d[..., 0]), -1) / d.norm(dim=-1, keepdim=True).clamp_min(
            1e-9
        )
        arc = _along(world)[0]
        wave = s["amplitude_mm"] * torch.sin(2 * math.pi * arc / s["wavelength_mm"])
        xy = pts[..., :2] + normal * wave[..., None]
        return _strokes_ink(world, torch.cat((xy, pts[..., 2:]), -1), world.schedule)
    if s["form"] == "missing":
        keep = [i for i in range(pts.shape[0]) if i != s["stroke"] % pts.shape[0]]
        return _strokes_ink(world, pts[keep]) if keep else np.zeros(world.canvas.shape)
    page = _marks_ink(world, _marks(world))
    if s["form"] == "twice":  # one stroke written again, a little to the side
        again = pts[s["stroke"] % pts.shape[0]].clone()
        again[:, :2] += torch.tensor(s["offset_mm"], dtype=again.dtype)
        return np.maximum(page, _strokes_ink(world, again[None]))
    # splatter: drops flung near the strokes
    px = world.canvas.mm_per_px
    inked = np.argwhere(page > 0.5)
    out = page.copy()
    for _ in range(s["drops"]):
        y, x = inked[rng.integers(len(inked))] + rng.normal(0.0, 3.0 / px, 2)
        r = max(1, int(round(rng.uniform(0.2, 0.6) / px)))
        cv2.circle(out, (int(x), int(y)), r, 1.0, -1)
    return out


def _outside_strength(form: str):
    def draw(rng):
        if form == "wobble":
            return {
                "form": form,
                "amplitude_mm": float(rng.uniform(0.5, 1.0)),
                "wavelength_mm": float(rng.uniform(8.0, 15.0)),
            }
        if form == "splatter":
            return {"form": form, "drops": int(rng.integers(20, 60))}
        if form == "twice":
            angle, size = float(rng.uniform(0.0, 2 * math.pi)), float(rng.uniform(1.5, 3.0))
            return {
                "form": form,
                "stroke": int(rng.integers(64)),
                "offset_mm": [size * math.cos(angle), size * math.sin(angle)],
            }
        return {"form": form, "stroke": int(rng.integers(64))}

    return draw


def _none_write(world, s, rng):
    return _marks_ink(world, _marks(world))


def _forms() -> dict[str, Form]:
    forms = [Form("none", "none", lambda rng: {}, _none_write)]
    for order in (1, 2):
        for axes, height, start in (
            ("iso", True, "rest"),
            ("axes", False, "carried"),
            ("iso", False, "rest"),
            ("axes", True, "carried"),
        ):
            name = (
                f"lag {'first' if order == 1 else 'second'} {axes} "
                f"{'height' if height else 'flat'} {start}"
            )
            forms.append(Form(name, "lag", _lag_strength(order, axes, height, start), _lag_write))
    forms.append(
        Form(
            "lag delay",
            "lag",
            lambda rng: {"delay": float(rng.uniform(0.1, 0.25)), "start": "rest"},
            _lag_write,
        )
    )
    for driver in ("length", "time", "area"):
        for way in ("narrowing", "lightening"):
            curve = "linear" if (driver == "area") == (way == "narrowing") else "accelerating"
            forms.append(
                Form(
                    f"ink {driver} {way} {curve}",
                    "ink",
                    _ink_strength(driver, way, curve),
                    _ink_write,
                )
            )
    for form in ("blur", "dilation", "dwell"):
        forms.append(Form(f"bleed {form}", "bleed", _bleed_strength(form), _bleed_write))
    for form in ("offset", "tilt", "bend"):
        forms.append(Form(f"sheet {form}", "placement", _sheet_strength(form), _sheet_write))
    for form in ("similarity", "affine", "scaled"):
        forms.append(Form(f"scan {form}", "registration", _scan_strength(form), _scan_write))
    for form in ("wider", "narrower", "slower"):
        forms.append(Form(f"brush {form}", "brush", _brush_strength(form), _brush_write))
    for form in ("wobble", "splatter", "twice", "missing"):
        forms.append(Form(f"outside {form}", "outside", _outside_strength(form), _outside_write))
    return {f.name: f for f in forms}


#: name -> form, every family's.
FORMS: dict[str, Form] = _forms()


def scan(ink: np.ndarray, mm_per_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) page ink -> a uint8 gray scan: ink a little short of black, a slight
    optical blur (0.1 mm) and two gray levels of sensor noise."""
    gray = 255.0 * (1.0 - 0.94 * np.clip(ink, 0.0, 1.0))
    gray = cv2.GaussianBlur(gray, (0, 0), 0.1 / mm_per_px)
    gray = gray + rng.normal(0.0, 2.0, gray.shape)
    return np.clip(np.round(gray), 0, 255).astype(np.uint8)


def write(name: str, world: World, strength: dict, seed: int = 0) -> np.ndarray:
    """Write the world's character with form ``name`` at ``strength`` and scan it:
    (H, W) uint8, white paper and dark ink."""
    if name not in FORMS:
        raise TorchcalliError(f"unknown effect form {name!r}: use one of {', '.join(FORMS)}")
    rng = np.random.default_rng(seed)
    ink = FORMS[name].write(world, strength, rng).astype(np.float64)
    return scan(ink, world.canvas.mm_per_px, rng)
