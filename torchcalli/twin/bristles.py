"""The ``bristles`` effect of the twin: a brush of a few hundred hairs, each a bending cantilever.

The optimiser's dynamic brush (:mod:`torchcalli.brush.dynamic`, paper section
IV-B) paints one smooth teardrop per sample. A real brush is a bundle of hairs
that touch the paper, stick and slide each on its own, so its mark splits at
fast turns and frays where the brush lifts. This module is that brush, written
apart from the model (it shares no code with it), in numpy on the twin's fine
raster. Lengths are mm, times s, the paper frame as everywhere (x right, y down,
z press depth); each simulated hair stands for a clump of real ones.

The brush and its hairs:

- Hair i is rooted in the ferrule at ``root_i``, a place in the disc of radius
  ``belly_radius_mm`` around the handle's axis (packed: two hairs cannot take the
  same place), and hangs ``length_i`` below it. The ferrule stands
  ``hair_length_mm`` above the paper when the path's z is 0. The wet brush is
  gathered to a point: a hair at radius rho is shorter than the central ones by
  its shortfall ``taper_mm (rho / belly_radius_mm)^taper_power`` (the outer hairs
  end higher up the point), give or take a Gaussian ``length_scatter_mm``.
- Touch. The ferrule stands ``hair_length_mm - z`` above the paper, so hair i
  has the excess length ``e_i = z - shortfall_i``: it touches once the press
  passes its shortfall (e_i > 0), the central, longest hairs first.
- Splay. Pressing squashes the belly, which bulges sideways like a compressed
  elastic column: hair i comes down to the paper at its pivot
  ``handle + root_i (1 + splay_per_mm z)``, further out the harder the press and
  the further out the hair sits. That is the mark's width growing with z; the
  central hairs barely move, so the mark keeps a pointed tail.
- Bending. A hair cannot pass through the paper: it bends over and lays part
  of its excess flat, about ``lay_ratio e`` (the rest curls in the elbow; a
  clamped elastica does not fold into a corner). Its tip rests at that distance
  D0 from its pivot in whatever direction it lies (a bent-over hair is free in
  azimuth), and the bend pushes or pulls the tip radially: the lateral force per
  unit bending stiffness k is f = D0 - D along the line from the pivot to the
  tip, D their distance (nearer than D0 the hair is over-bent and pushes its tip
  out; farther it is stretched into a slant and pulls the tip back).
- Friction (Coulomb, stick-slip). The tip is pressed on the paper by the bend,
  ``stiffness_ratio`` k e, and by the ink's capillary pull, ``stiffness_ratio`` k
  ``adhesion_mm`` (which holds even a barely touching tip). It sticks while |f|
  stays within ``friction`` times that load / k (each hair's coefficient scattered
  by ``friction_scatter``) and slides once the bend overcomes it, until |f| falls
  within the kinetic limit, ``kinetic_ratio`` times the static one. A sliding tip
  is overdamped (a hair weighs micrograms; the ink film is viscous): its force in
  excess of the kinetic limit relaxes with the time constant ``slip_time_s``
  (viscous drag over k), and it comes to rest within 10 um of that limit, where
  static friction takes over again. A moving pivot so drags its tip behind it on a
  tractrix: on a straight stroke each tip trails its pivot by about
  D0 + mu_k stiffness_ratio (e + adhesion_mm) + slip_time_s * speed, the long
  central hairs the most: the drag of the model, the tail behind the root.
- Buckling. Pushed back along the part of it that lies on the paper (its pivot
  coming at its stuck tip, as at a sharp turn), a hair buckles sideways, to the
  side it naturally curls to (drawn per hair), and its tip swings round the
  pivot rather than straight out: the pushed hairs part to both sides. A hair
  that has only just landed is pushed straight out, away from the bundle's axis
  (its neighbours hold the centre), while the wet point holds together and folds
  over as one to the side the brush leans to (drawn per brush): pressed straight
  down, the belly blooms and the point folds over.
- Reach. An inextensible hair of length l rooted H above the paper reaches at
  most sqrt(l^2 - H^2) from its pivot; a tip farther out is pulled in (the hair
  is taut). This bites at the lift.
- Contact. A touching hair lies on the paper from its tip back towards its pivot
  over ``lay_ratio`` times c = (l^2 - H^2 - D^2) / (2 (l - D)), the flat length of
  an inextensible hair bent into two straight pieces (root to heel, heel to tip),
  which vanishes as the hair is pulled taut; pushed shorter than that span
  (D < flat), the surplus arches the middle of the belly off the paper and only
  2 D - flat near the tip still touches. A sliding hair's lying part is dragged
  into line with its pivot; a stuck one is held where it lay by the friction
  along it. It inks a band of ``contact_radius_mm`` around that segment.
- Ink. Each sub-step paints the band that each touching hair's contact swept,
  the union of all of them over the stroke (max). A wet hair needs about
  ``wetting_time_s`` on a point of paper to wet it (the capillary bridge forms
  and the fibres draw the ink in): the band's darkness is the hair's wetness
  times 1 - exp(-stay / wetting_time_s), stay = the hair's contact area over the
  paper area it sweeps per second. A hair dragged along its length stays long
  on each point and inks it fully; one flicked sideways across the paper, or
  any hair at high speed, marks it faintly. Each hair has its own load in the
  reservoir (``Reservoir(ink_cfg, n=hairs)``) and lays ink over the paper it swept.
- In the air a hair keeps the bend it left the paper with (the wet bundle is held
  by the ink's cohesion), so a brush written on without dipping starts the next
  stroke as it ended; a dip gathers every hair straight again.

What follows, that the model's single teardrop cannot do: at a sharp turn each
tip stays stuck until its own bend overcomes its own friction, so the hairs let
go at different times and some part to either side, the tips of the moving ones
lag ``slip_time_s`` times the speed and cut the corner, and the bellies swept
sideways at speed barely wet the paper: the corner of a fast turn splits and
frays. At a lift the press falls below one shortfall after another, the shortest
hairs leaving first: the longest ones leave the paper last, and the stroke ends
in a few thin streaks of little contact.

The time step: the path is interpolated linearly in time to sub-steps over which
the handle moves at most ``substep_mm`` (a tip is never carried past its friction
circle, a few tenths of a mm, between two checks of the stick/slip rule) and that
last at most ``slip_time_s``; the slide uses the exact exponential of the
overdamped equation, so it is stable at any step, and the bound keeps its frozen
direction and pivot accurate.

The bands are filled by cv2 on the fine raster without anti-aliasing (the
twin's supersampled raster is area-averaged to the scan); the dwell adds each
sub-step's duration where its bands cover a pixel, exact for a contact at rest
and at most one sub-step (a few ms) long where a contact sweeps past.
All images are float64 (H, W) on the twin's fine raster (:class:`Raster`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.twin.ink import Reservoir, wetness
from torchcalli.twin.raster import Raster, StrokePath

__all__ = ["BristlesConfig", "HairState", "paint", "validate"]

#: Fixed-point bits of cv2's polygon vertices (1/16 px).
_SHIFT = 4
#: Grey levels the hairs' wetness is drawn with (the ink is drawn per level).
_LEVELS = 32
#: mm: a tip that sits exactly on its pivot leaves in the direction its hair bends to.
_EPS_MM = 1e-3
#: Clip of the Gaussian scatters, in standard deviations (no hair twice as long as the brush).
_CLIP_SIGMA = 2.5
#: Direction a pushed tip slides in: its hair buckles 60 degrees off the line from its pivot.
_BUCKLE_COS, _BUCKLE_SIN = 0.5, math.sqrt(3.0) / 2.0
#: mm: a sliding tip whose bend is within this of the kinetic limit comes to rest (10 um).
_CREEP_MM = 0.01
#: How strongly the wet point holds together when it folds over: the fold's weight against
#: a hair's own outward direction, root / belly radius (1 at the bundle's edge).
_FOLD = 0.5
#: Largest random shift of a hair from its packed place, in hair spacings.
_JITTER = 0.4


@dataclass
class BristlesConfig:
    """A brush of ``hairs`` bending, sticking and sliding hairs (``twin.bristles``).

    The defaults are a 30 mm brush (the authors' tip length, with a 2.8 mm wide
    belly and a 25 mm point) whose mark on a straight stroke at 20 mm/s, over six
    seeds, is 0-20 % wider than the model's Width(z) = 1.19 z - 0.32 mm at z = 2 mm
    and within 10 % of it at z = 4 and 6 mm, with a tail from its widest point to
    its end of 2.2, 4.0 and 5.2 mm at z = 2, 4, 6 mm against Drag(z) = 0.66 z + 1.03
    = 2.4, 3.7 and 5.0 mm. What the hairs add (splits, frays, a lag that grows with
    speed, a start where the point folds over) is the physics the model leaves out.

    Attributes:
        enabled: paint with the hairs; off, the twin uses the model's brush.
        hairs: number of simulated hairs (each a clump of real ones). [1, 100000]
        hair_length_mm: length of the central hairs, ferrule to tip. (0, 500]
        length_scatter_mm: standard deviation of each hair's length, mm. [0, hair_length_mm / 10]
        belly_radius_mm: radius of the hair bundle in the ferrule. (0, 50]
        taper_mm: how much shorter the outermost hairs are than the central ones:
            the gathered point's length. [0, hair_length_mm)
        taper_power: profile of the point: a hair at radius rho is shorter by
            taper_mm (rho / belly_radius_mm)^taper_power (1 a cone, 2 a paraboloid). [0.25, 8]
        splay_per_mm: how far the pressed belly spreads, per mm of press: pivot =
            root (1 + splay_per_mm z), 1/mm. [0, 10]
        lay_ratio: fraction of a hair's excess length that lies flat on the paper
            (its tip's rest distance from the pivot, per mm of excess). (0, 1]
        friction: static friction coefficient of a wet hair tip on paper. [0, 10]
        kinetic_ratio: kinetic over static friction coefficient. (0, 1]
        friction_scatter: relative standard deviation of each hair's friction. [0, 1]
        stiffness_ratio: normal force on the paper per mm of excess, over the
            hair's lateral bending stiffness (a dimensionless N / (k e)): the friction
            circle's radius is friction stiffness_ratio (e + adhesion_mm). [0, 10]
        adhesion_mm: the ink's capillary pull of a touching hair onto the paper, as the
            excess length whose bend would press as hard, mm. [0, 100]
        slip_time_s: relaxation time of a sliding tip (viscous drag of the ink
            film over the bending stiffness), s: a 0.1 mm keratin hair 25 mm long
            (k ~ 4 mN/m) lying 3 mm in a 10 um film of ink of 5 mPa s gives ~40 ms. (0, 1]
        contact_radius_mm: half-width of the band of paper a touching hair inks. (0, 5]
        wetting_time_s: time a wet hair needs on a point of paper to ink it fully
            (darkness 1 - exp(-contact time / wetting_time_s)), s. (0, 1]
        substep_mm: the most the handle moves in one sub-step of the hair dynamics. (0, 1]
    """

    enabled: bool = False
    hairs: int = 300
    hair_length_mm: float = 30.0
    length_scatter_mm: float = 0.7
    belly_radius_mm: float = 1.4
    taper_mm: float = 25.0
    taper_power: float = 2.0
    splay_per_mm: float = 0.7
    lay_ratio: float = 0.7
    friction: float = 0.7
    kinetic_ratio: float = 0.5
    friction_scatter: float = 0.25
    stiffness_ratio: float = 0.5
    adhesion_mm: float = 1.5
    slip_time_s: float = 0.02
    contact_radius_mm: float = 0.12
    wetting_time_s: float = 0.004
    substep_mm: float = 0.1

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` for a setting out of its range."""
        validate(self)


# allowed range of each field: low, high, whether each end is allowed; a callable bound is
# read from the fields before it (already checked)
_RANGES = {
    "hairs": (1, 100000, True, True),
    "hair_length_mm": (0.0, 500.0, False, True),
    "length_scatter_mm": (0.0, lambda c: c.hair_length_mm / 10.0, True, True),
    "belly_radius_mm": (0.0, 50.0, False, True),
    "taper_mm": (0.0, lambda c: c.hair_length_mm, True, False),
    "taper_power": (0.25, 8.0, True, True),
    "splay_per_mm": (0.0, 10.0, True, True),
    "lay_ratio": (0.0, 1.0, False, True),
    "friction": (0.0, 10.0, True, True),
    "kinetic_ratio": (0.0, 1.0, False, True),
    "friction_scatter": (0.0, 1.0, True, True),
    "stiffness_ratio": (0.0, 10.0, True, True),
    "adhesion_mm": (0.0, 100.0, True, True),
    "slip_time_s": (0.0, 1.0, False, True),
    "contact_radius_mm": (0.0, 5.0, False, True),
    "wetting_time_s": (0.0, 1.0, False, True),
    "substep_mm": (0.0, 1.0, False, True),
}


def validate(cfg: BristlesConfig) -> None:
    """Raise :class:`TorchcalliError` for an impossible setting, naming the field.

    The message is one line: ``twin.bristles.<field> = <value> is out of range: use [a, b]``.
    """
    if not isinstance(cfg, BristlesConfig):
        raise TorchcalliError(f"twin.bristles must be a BristlesConfig, got {type(cfg).__name__}")
    check_enabled("twin.bristles", cfg)
    check_ranges("twin.bristles", cfg, _RANGES, integers=("hairs",))


@dataclass(frozen=True)
class HairState:
    """The brush between strokes: its hairs and how they are bent.

    Attributes:
        root: (n, 2) mm, each hair's place in the ferrule, from the handle's axis.
        length: (n,) mm, each hair's length below the ferrule.
        friction: (n,) each hair's static friction coefficient.
        curl: (n,) +1 or -1, the side each hair bends to when pushed along its length.
        fold: (2,) unit, the side the wet point folds over to when pressed straight down.
        offset: (n, 2) mm, each tip minus its pivot (zeros: freshly dipped, gathered).
    """

    root: np.ndarray
    length: np.ndarray
    friction: np.ndarray
    curl: np.ndarray
    fold: np.ndarray
    offset: np.ndarray


def _new_brush(cfg: BristlesConfig, rng: np.random.Generator) -> HairState:
    """Draw the hairs: packed over the ferrule's disc, lengths from the point's taper.

    Hairs are packed side by side in the ferrule, not scattered independently (two
    hairs cannot take the same place): their places are Vogel's sunflower packing of
    the disc (equal area per hair), turned by a random angle and each moved by a
    random fraction of the spacing.
    """
    n = int(cfg.hairs)
    k = np.arange(n)
    spin = rng.random() * (2.0 * math.pi)
    phi = spin + k * (math.pi * (3.0 - math.sqrt(5.0)))  # the golden angle
    u = np.sqrt((k + 0.5) / n)  # radius / belly radius, equal area per hair
    root = (cfg.belly_radius_mm * u)[:, None] * np.stack((np.cos(phi), np.sin(phi)), axis=1)
    spacing = cfg.belly_radius_mm * math.sqrt(math.pi / n)
    j_r = _JITTER * spacing * np.sqrt(rng.random(n))
    j_a = rng.random(n) * (2.0 * math.pi)
    root = root + j_r[:, None] * np.stack((np.cos(j_a), np.sin(j_a)), axis=1)
    rho = np.linalg.norm(root, axis=1)
    root *= (np.minimum(rho, cfg.belly_radius_mm) / np.where(rho > 0, rho, 1.0))[:, None]
    u = np.linalg.norm(root, axis=1) / cfg.belly_radius_mm
    g_len = np.clip(rng.standard_normal(n), -_CLIP_SIGMA, _CLIP_SIGMA)
    g_mu = np.clip(rng.standard_normal(n), -_CLIP_SIGMA, _CLIP_SIGMA)
    length = cfg.hair_length_mm - cfg.taper_mm * u**cfg.taper_power + cfg.length_scatter_mm * g_len
    length = np.maximum(length, 0.01 * cfg.hair_length_mm)  # a stub, never a negative length
    # a friction coefficient cannot turn negative: the scatter is relative, clipped at 5 %
    mu = cfg.friction * np.clip(1.0 + cfg.friction_scatter * g_mu, 0.05, None)
    curl = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    a = rng.random() * (2.0 * math.pi)
    fold = np.array([math.cos(a), math.sin(a)])
    return HairState(
        root=root, length=length, friction=mu, curl=curl, fold=fold, offset=np.zeros((n, 2))
    )


def _check_inputs(path, raster, reservoir, rng, cfg, state) -> None:
    validate(cfg)
    if not isinstance(path, StrokePath):
        raise TorchcalliError(f"twin.bristles paints a StrokePath, got {type(path).__name__}")
    t = np.asarray(path.t)
    p = np.asarray(path.points)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1 or t.shape != (p.shape[0],):
        raise TorchcalliError(
            f"stroke {path.stroke}: path.points must be (K, 3) mm and path.t (K,) s, "
            f"got {p.shape} and {t.shape}"
        )
    if not (np.isfinite(p).all() and np.isfinite(t).all()):
        raise TorchcalliError(f"stroke {path.stroke}: the path has a NaN or infinite point or time")
    if (np.diff(t) < 0).any():
        raise TorchcalliError(f"stroke {path.stroke}: path.t must be non-decreasing")
    if not isinstance(raster, Raster):
        raise TorchcalliError(f"twin.bristles paints on a Raster, got {type(raster).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TorchcalliError(f"rng must be a numpy Generator, got {type(rng).__name__}")
    if reservoir is not None and np.shape(reservoir.load) != (cfg.hairs,):
        raise TorchcalliError(
            f"the reservoir must hold one load per hair: Reservoir(cfg, n={cfg.hairs}), "
            f"got {np.shape(reservoir.load)}"
        )
    if state is not None:
        if not isinstance(state, HairState):
            raise TorchcalliError(f"state must be a HairState or None, got {type(state).__name__}")
        if state.length.shape != (cfg.hairs,):
            raise TorchcalliError(
                f"the carried HairState has {state.length.shape[0]} hairs, "
                f"twin.bristles.hairs = {cfg.hairs}: start from state=None"
            )


def _substeps(t: np.ndarray, p: np.ndarray, cfg: BristlesConfig) -> tuple[np.ndarray, np.ndarray]:
    """The path interpolated linearly in time to sub-steps (see the module's notes).

    Returns:
        times (N + 1,) s and points (N + 1, 3) mm, starting at the path's first sample.
    """
    if p.shape[0] == 1:
        return t.copy(), p.copy()
    dist = np.linalg.norm(np.diff(p, axis=0), axis=1)
    dt = np.diff(t)
    n = np.maximum(np.ceil(dist / cfg.substep_mm), np.ceil(dt / cfg.slip_time_s))
    n = np.maximum(n, 1).astype(np.int64)
    seg = np.repeat(np.arange(n.size), n)  # segment of each sub-step
    first = np.cumsum(n) - n
    frac = (np.arange(seg.size) - first[seg] + 1) / n[seg]  # (0, 1], ends on the sample
    pts = p[seg] + frac[:, None] * (p[seg + 1] - p[seg])
    ts = t[seg] + frac * dt[seg]
    return np.concatenate((t[:1], ts)), np.concatenate((p[:1], pts))


def _to_cv(xy_mm: np.ndarray, raster: Raster) -> np.ndarray:
    """mm -> cv2's fixed-point pixel coordinates (pixel i's centre is at i + 0.5 px)."""
    px = np.clip(raster.to_px(xy_mm) - 0.5, -(2.0**24), 2.0**24)  # far off the raster: clipped
    return np.round(px * (1 << _SHIFT)).astype(np.int32)


def paint(
    path: StrokePath,
    raster: Raster,
    reservoir: Reservoir | None,
    rng: np.random.Generator,
    cfg: BristlesConfig,
    state: HairState | None = None,
) -> tuple[np.ndarray, np.ndarray, HairState]:
    """Ink one stroke with the bristle brush.

    Args:
        path: the stroke's tip path on the paper: t (K,) s, points (K, 3) mm.
        raster: the fine raster.
        reservoir: the hairs' ink, ``Reservoir(ink_cfg, n=cfg.hairs)``, refilled by
            the caller at a dip; None: always full.
        rng: draws the hairs (place in the ferrule, length, friction, curl) when
            ``state`` is None; the same seed gives the same ink bit for bit.
        cfg: the brush.
        state: the brush as the previous stroke left it, or None for a new brush.
            With ``path.dipped`` its hairs are kept and gathered straight.
    Returns:
        ink (H, W) in [0, 1] (darkness), dwell (H, W) s (how long the hairs'
        contact covered each pixel) and the brush at the end of the stroke.
    """
    _check_inputs(path, raster, reservoir, rng, cfg, state)
    brush = _new_brush(cfg, rng) if state is None else state
    t, pts = _substeps(
        np.asarray(path.t, dtype=np.float64), np.asarray(path.points, dtype=np.float64), cfg
    )
    ink, dwell = raster.zeros(), raster.zeros()
    root, length, mu_s, curl = brush.root, brush.length, brush.friction, brush.curl
    n = length.size
    # a hair pressed straight down bends away from the bundle's axis (its neighbours hold
    # the centre), but the wet point holds together and folds over as one, to the side
    # the brush leans to: outer hairs splay out, the central ones follow the point
    lean = root / cfg.belly_radius_mm + _FOLD * brush.fold
    radial = lean / np.linalg.norm(lean, axis=1, keepdims=True)
    mu_k = cfg.kinetic_ratio * mu_s
    lay, r_c = cfg.lay_ratio, cfg.contact_radius_mm
    thick = max(1, int(round(2.0 * r_c / raster.mm_per_px)))
    ink_cfg = reservoir.cfg if reservoir is not None else None

    offset = np.zeros((n, 2)) if path.dipped else brush.offset.copy()  # tip - pivot
    tip = np.zeros((n, 2))
    belly = radial.copy()  # unit, pivot side to tip, along the part lying on the paper
    heel = np.zeros((n, 2))
    sliding = np.zeros(n, dtype=bool)
    touch = np.zeros(n, dtype=bool)
    lying = np.zeros(n, dtype=bool)
    for j in range(pts.shape[0]):
        x, y, z = pts[j]
        dt = t[j] - t[j - 1] if j else 0.0
        heel_prev, tip_prev, touch_prev = heel, tip, touch
        pivot = np.array([x, y]) + root * (1.0 + cfg.splay_per_mm * max(z, 0.0))
        height = cfg.hair_length_mm - z  # of the ferrule above the paper
        e = length - height  # excess length: > 0 once the press passes the hair's shortfall
        touch = e > 0
        held = touch & touch_prev
        # a hair in the air (or just landing) hangs with the bend it left the paper with
        tip = np.where(held[:, None], tip, pivot + offset)
        if not touch.any():
            sliding[:] = False
            lying[:] = False
            heel = tip
            continue

        d_hat, dist = _direction(tip - pivot, radial)
        f = lay * e - dist  # radial bending force on the tip / k, mm: + pushes out
        # friction circle radii, mm (Coulomb: mu N / k); the normal force is the bend's
        # push plus the ink's capillary pull, which holds even a barely touching tip
        load = cfg.stiffness_ratio * (e + cfg.adhesion_mm)
        sliding = touch & (sliding | (np.abs(f) > mu_s * load))  # static limit: it lets go
        excess = np.abs(f) - mu_k * load
        # inside the kinetic limit a sliding tip stops and sticks; so does one that has
        # all but reached it (the exponential never does), as static friction takes over
        # again at rest
        sliding &= excess > _CREEP_MM
        # overdamped slide: the excess over the kinetic limit decays as exp(-dt / slip_time)
        step = np.where(sliding, excess * -math.expm1(-dt / cfg.slip_time_s), 0.0)
        # stretched (f < 0), the tip is pulled straight towards its pivot; pushed (f > 0)
        # along the part of it lying on the paper, the hair buckles to the side it curls
        # to, so its tip swings round the pivot; one just landed is pushed straight out
        normal = np.stack((-d_hat[:, 1], d_hat[:, 0]), axis=1) * curl[:, None]
        buckle = np.where(lying[:, None], _BUCKLE_COS * d_hat + _BUCKLE_SIN * normal, d_hat)
        tip = tip + np.where((f > 0)[:, None], buckle, -d_hat) * step[:, None]
        d_hat, dist = _direction(tip - pivot, radial)
        # an inextensible hair reaches at most sqrt(l^2 - H^2) from its pivot: taut, its
        # tip is dragged in
        reach2 = length**2 - height**2  # > 0 where touching (l > H)
        reach = np.sqrt(np.maximum(reach2, 0.0))
        taut = touch & (dist > reach)
        dist = np.minimum(dist, reach)
        tip = np.where(taut[:, None], pivot + d_hat * dist[:, None], tip)
        # a sliding hair's lying part is dragged into line with its pivot; a stuck one is
        # held by friction along its whole length where it lay
        belly = np.where((sliding | taut | ~held)[:, None], d_hat, belly)
        # the flat length of the bent hair, from its tip back towards its pivot; pushed
        # shorter than that (dist < flat), the surplus arches the belly off the paper
        flat = lay * (reach2 - dist**2) / (2.0 * np.maximum(length - dist, 1e-9))
        contact = np.where(touch, np.clip(np.minimum(flat, 2.0 * dist - flat), 0.0, None), 0.0)
        heel = tip - belly * contact[:, None]
        offset = tip - pivot
        lying = contact > 0

        # ink: the band each touching hair's contact swept during this sub-step
        h0 = np.where(held[:, None], heel_prev, heel)
        t0 = np.where(held[:, None], tip_prev, tip)
        d_heel, d_tip = heel - h0, tip - t0
        move = 0.5 * (np.linalg.norm(d_heel, axis=1) + np.linalg.norm(d_tip, axis=1))
        side_move = 0.5 * (np.abs(_cross(d_heel, belly)) + np.abs(_cross(d_tip, belly)))
        # paper newly swept: the lying part moving sideways, its round ends any way
        swept = np.where(touch, contact * side_move + 2.0 * r_c * move, 0.0)
        # how long the contact stays over each point it sweeps: its own area over the area
        # it sweeps per second; a contact at rest stays for good, and no time lays no ink
        own = 2.0 * r_c * (contact + 2.0 * r_c)
        rest = np.inf if dt > 0 else 0.0
        stay = np.where(swept > 0, dt * own / np.where(swept > 0, swept, 1.0), rest)
        wet = np.ones(n) if reservoir is None else wetness(reservoir.lay(swept), ink_cfg)
        dark = wet * -np.expm1(-stay / cfg.wetting_time_s)
        quad = np.stack((h0[touch], t0[touch], tip[touch], heel[touch]), axis=1)  # (m, 4, 2)
        _draw(quad, dark[touch], raster, thick, dt, ink, dwell)
    final = HairState(
        root=root, length=length, friction=mu_s, curl=curl, fold=brush.fold, offset=offset
    )
    return ink, dwell, final


def _direction(delta: np.ndarray, radial: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (n, 2) from the pivots to the tips and their distances (n,) mm.

    A tip on its pivot takes the direction its hair bends to when pressed (``radial``).
    """
    dvec = delta + _EPS_MM * radial
    return dvec / np.linalg.norm(dvec, axis=1, keepdims=True), np.linalg.norm(delta, axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the cross product of (n, 2) rows."""
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def _draw(quad, wet, raster: Raster, thick: int, dt: float, ink, dwell) -> None:
    """Fill each hair's swept band into a window of the fine raster; ink by max, dwell by sum.

    Args:
        quad: (m, 4, 2) mm: heel and tip before, tip and heel after the sub-step.
        wet: (m,) each hair's wetness in [0, 1].
    """
    cv = _to_cv(quad, raster)
    pad = thick + 2
    lo = np.floor(cv.reshape(-1, 2).min(axis=0) / (1 << _SHIFT)).astype(int) - pad
    hi = np.ceil(cv.reshape(-1, 2).max(axis=0) / (1 << _SHIFT)).astype(int) + pad + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, raster.side)
    if (hi <= lo).any():
        return  # off the raster
    cv = cv - (lo << _SHIFT).astype(np.int32)
    shape = (int(hi[1] - lo[1]), int(hi[0] - lo[0]))
    view = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
    cover = np.zeros(shape, dtype=np.uint8)
    _fill(cover, cv, 255, thick)
    cov = cover * (1.0 / 255.0)
    dwell[view] += dt * cov
    level = np.round(wet * _LEVELS).astype(np.int64)
    if (level == _LEVELS).all():
        np.maximum(ink[view], cov, out=ink[view])
        return
    # drier hairs first, wetter over them: within a sub-step the darker contact wins
    dark = np.zeros(shape, dtype=np.uint8)
    for lv in np.unique(level):
        if lv == 0:
            continue
        _fill(dark, cv[level == lv], int(round(255 * lv / _LEVELS)), thick)
    np.maximum(ink[view], dark * (1.0 / 255.0), out=ink[view])


def _fill(img: np.ndarray, cv: np.ndarray, color: int, thick: int) -> None:
    """Swept bands: the quadrilaterals filled and outlined with round-capped lines of ``thick``."""
    polys = np.ascontiguousarray(cv)
    cv2.fillPoly(img, polys, color, lineType=cv2.LINE_8, shift=_SHIFT)
    cv2.polylines(img, polys, True, color, thickness=thick, lineType=cv2.LINE_8, shift=_SHIFT)
