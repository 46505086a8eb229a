"""Which unmodelled effect explains the gap, and how far it shrinks: fit, hold out, select.

Given the registered observation of a character and the model that wrote it,
every catalog hypothesis is fitted in one Levenberg-Marquardt batch
(:mod:`torchcalli.lm`): problems are (hypothesis, fold) pairs, each fitting the
hypothesis' few parameters to the observed ink of the fold's training strokes
and scored on the fold's held-out strokes (the pixels that stroke owns, within
a few mm of its simulated ink); one more problem per hypothesis fits all strokes
for the reported parameters. Effects are added greedily: the one that shrinks
the held-out gap most, penalised by its parameter count, then the next one as
long as it shrinks what is left by ``min_gain``; the set explains the gap when it
shrinks the held-out gap by ``min_shrink``.

Verdict: the chosen effects; ``none`` when the gap is no larger than the scan's
noise allows; ``unexplained`` when no candidate shrinks the held-out gap by
``min_shrink``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch
from torch import Tensor

from torchcalli import lm
from torchcalli.canvas import Canvas
from torchcalli.checks import check_ranges
from torchcalli.effects import CATALOG
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import iou
from torchcalli.sim2real.model import Layout, Scene, render

__all__ = ["DiagnoseConfig", "Fit", "fit_hypotheses", "select_effects", "stroke_regions"]

NONE, UNEXPLAINED = "none", "unexplained"
#: Problems rendered together.
CHUNK = 12
#: Forward-difference step, as a fraction of each parameter's scale.
FD_STEP = 1e-4


@dataclass
class DiagnoseConfig:
    """How the diagnosis fits and decides (``diagnose:``).

    Attributes:
        pixels: side of the diagnosis raster (the character box).
        folds: held-out folds: stroke s is held out in fold s mod folds.
        region_mm: a stroke owns the pixels within this distance of its simulated ink.
        min_shrink: an effect explains the gap when it shrinks the held-out gap by
            at least this fraction.
        min_gain: a further effect must shrink the held-out gap that is left by this
            (the set grows from the best single effect, even one below ``min_shrink``;
            on real scans, whose rest is several small effects, 0.02 lets them add up).
        param_penalty: score = held-out gap (1 + param_penalty k), k parameters.
        max_effects: at most this many effects in a verdict.
        none_iou: the gap is within the scan's noise (and the rasterisers' few
            tenths of a pixel) when the registered scan and the simulation overlap at
            least this well (IoU, ink > 0.5): the verdict is ``none``. The twin's
            writing without an effect, through a noisy scan, overlaps 0.992-0.994 (the
            50 embedded characters, and the validation's seeds 2 and 3); the faintest
            paper bleed of those seeds 0.971-0.979.
        none_shrink: ... unless an effect shrinks the held-out gap by at least this:
            then the gap is the effect's, however small (ink that lightens changes the
            gray of the strokes more than their contours).
        close_call: when the runner-up single effect scores within this factor of the
            best, the two are fitted again on a raster twice as fine and that fit
            decides (1: never): a sheet 0.5-0.9 mm high and a 0.35 mm bleed both
            widen the strokes by a fraction of a 0.94 mm pixel; at 128 px the bleed
            shrank the held-out gap more (93 % against the sheet's 85 % on 山,
            validation seed 7: scores 2.2x apart), at 256 px the sheet (98 % against
            96 %).
        prior: weight of the weak prior (theta - identity) / scale of each parameter.
        candidates: the catalog effects tried (empty: all).
        max_iters: LM iterations per round.
    """

    pixels: int = 128
    folds: int = 2
    region_mm: float = 3.0
    min_shrink: float = 0.2
    min_gain: float = 0.25
    param_penalty: float = 0.05
    max_effects: int = 3
    none_iou: float = 0.985
    none_shrink: float = 0.8
    close_call: float = 2.5
    prior: float = 1.0
    candidates: list[str] = field(default_factory=list)
    max_iters: int = 15

    def check(self, prefix: str = "diagnose") -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``diagnose.<field>``; a
        stroke's region reaches at most 20 mm past its ink (a sixth of the default box:
        inf overflowed the dilation), the weights and counts stay modest."""
        fraction = (0.0, 1.0, True, False)
        check_ranges(
            prefix,
            self,
            {
                "pixels": (32, 1024, True, True, "px"),
                "folds": (2, 64, True, True),
                "region_mm": (0.0, 20.0, False, True, "mm"),
                "min_shrink": fraction,
                "min_gain": fraction,
                "param_penalty": (0.0, 10.0, True, True),
                "max_effects": (1, len(CATALOG), True, True),
                "none_iou": fraction,
                "none_shrink": (0.0, 1.0, True, True),
                "close_call": (1.0, 100.0, True, True, "(1: never)"),
                "prior": (0.0, 100.0, True, True),
                "max_iters": (1, 1000, True, True),
            },
            integers=("pixels", "folds", "max_effects", "max_iters"),
        )
        unknown = sorted(set(self.candidates) - set(CATALOG))
        if unknown:
            raise TorchcalliError(
                f"{prefix}.candidates: unknown effect {unknown[0]!r}; the catalog has "
                f"{', '.join(CATALOG)}"
            )


def stroke_regions(simulated_strokes: Tensor, canvas: Canvas, radius_mm: float) -> Tensor:
    """(S, H, W) bool: the pixels each stroke owns, within ``radius_mm`` of its ink > 0.5."""
    r = max(1, round(radius_mm / canvas.mm_per_px))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    masks = [(s > 0.5).cpu().numpy().astype(np.uint8) for s in simulated_strokes]
    return torch.from_numpy(np.stack([cv2.dilate(m, disk) > 0 for m in masks]))


def fold_masks(regions: Tensor, folds: int) -> tuple[Tensor, Tensor, Tensor]:
    """Training and held-out strokes and pixels of each fold.

    Stroke s is held out in fold s mod F; a pixel that both a training and a
    held-out stroke own belongs to neither. A one-stroke character cannot hold a
    stroke out: its only fold trains and scores on the same stroke.

    Returns:
        held (F, S) bool, the held-out strokes; train, test (F, H, W) bool pixels.
    """
    s = regions.shape[0]
    if s == 1:
        return torch.ones(1, 1, dtype=torch.bool), regions.clone(), regions.clone()
    folds = min(folds, s)
    held = torch.stack([torch.tensor([k % folds == f for k in range(s)]) for f in range(folds)])
    train, test = [], []
    for h in held:
        a, b = regions[~h].any(0), regions[h].any(0)
        train.append(a & ~b)
        test.append(b & ~a)
    return held, torch.stack(train), torch.stack(test)


@dataclass(frozen=True)
class Fit:
    """One hypothesis, fitted.

    Attributes:
        effects: the catalog effects it adds to the model.
        params: {effect: {parameter: value}} fitted on all strokes.
        heldout_before, heldout_after: summed squared ink error on the held-out
            strokes without and with the effects (each fold's own fit).
        iou_after: IoU of the all-strokes fit with the observation.
        n_params: parameters it adds.
        folds: {effect: (F, k)} each fold's own fit.
    """

    effects: tuple[str, ...]
    params: dict
    heldout_before: float
    heldout_after: float
    iou_after: float
    n_params: int
    folds: dict = field(default_factory=dict, repr=False)

    @property
    def shrink(self) -> float:
        """Fraction of the held-out gap the effects remove."""
        if self.heldout_before <= 0:
            return 0.0
        return 1.0 - self.heldout_after / self.heldout_before

    def score(self, penalty: float) -> float:
        return self.heldout_after * (1.0 + penalty * self.n_params)


def solve_params(
    residual: Callable[[Tensor, Tensor], Tensor],
    x0: Tensor,
    active: Tensor,
    layout: Layout,
    cfg: DiagnoseConfig,
) -> tuple[Tensor, lm.LMInfo]:
    """LM on effect parameters (B, P) within the catalog's bounds, ``active`` (B, P) the
    ones each problem varies; the Jacobian by forward differences of those only (a
    hypothesis has a few of the catalog's P), every perturbed problem in one batch:
    the model is smooth in its parameters and float64, so a step of 1e-4 of each
    parameter's scale is accurate to about that."""
    scale, upper = layout.column("scale").to(x0), layout.column("upper").to(x0)

    def jacobian(x: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
        with torch.no_grad():
            r = residual(x, index)
            rows_j, cols_j = active[index].nonzero(as_tuple=True)
            step = FD_STEP * scale[cols_j]
            step = torch.where(x[rows_j, cols_j] + step > upper[cols_j], -step, step)
            shifted = x[rows_j].clone()
            shifted[torch.arange(len(rows_j)), cols_j] += step
            moved = residual(shifted, index[rows_j])
        jac = torch.zeros(len(index), r.shape[1], x.shape[1], dtype=x.dtype)
        jac[rows_j, :, cols_j] = (moved - r[rows_j]) / step[:, None]
        return r, jac

    solver = lm.LMConfig(max_iters=cfg.max_iters, cost_tol=1e-5, step_tol=1e-5)
    lower = layout.column("lower").to(x0)
    return lm.solve(
        residual, x0, jacobian=jacobian, lower=lower, upper=upper, active=active, cfg=solver
    )


def fit_hypotheses(
    scene: Scene,
    observed: Tensor,
    hypotheses: list[tuple[str, ...]],
    folds: tuple[Tensor, Tensor, Tensor],
    cfg: DiagnoseConfig,
    warm: dict[str, Tensor] | None = None,
) -> list[Fit]:
    """Fit every hypothesis on every fold in one LM batch and score it on held-out strokes.

    Args:
        scene: the model's writing of the character (on the diagnosis raster).
        observed: (H, W) registered observed ink on the same raster.
        hypotheses: each a tuple of catalog effect names.
        folds: (held (F, S), train (F, H, W), test (F, H, W)) from :func:`fold_masks`.
        cfg: the diagnosis settings.
        warm: (F, k) fold fits of effects fitted before, to start their parameters
            from (the greedy rounds); the others start at their ``start``.
    Returns:
        One :class:`Fit` per hypothesis, in order; its parameters are the mean of
        the folds' fits, its ``folds`` the fits themselves.
    """
    held, train, test = folds
    layout = Layout.of()
    dtype = torch.float64
    observed = observed.to(dtype)
    n_folds, n_strokes = held.shape
    # every (hypothesis, fold) problem from its start, and from each other start of its
    # effects not warm-started (Effect.restarts); the best fit of each problem is kept
    tries = [
        [{}]
        + [
            {name: alt}
            for name in names
            if not (warm and name in warm)
            for alt in CATALOG[name].restarts
        ]
        for names in hypotheses
    ]
    rows = [(h, f, t) for h in range(len(hypotheses)) for f in range(n_folds) for t in tries[h]]
    fold_of = torch.tensor([f for _, f, _ in rows])
    identity, start = layout.column("identity"), layout.column("start")
    scale = layout.column("scale")
    active = torch.stack([layout.mask(hypotheses[h]) for h, _, _ in rows])
    x0 = torch.where(active, start, identity).to(dtype)
    for b, (h, f, other) in enumerate(rows):
        for name in hypotheses[h]:
            sl = layout.slices[layout.index(name)]
            if warm and name in warm:
                x0[b, sl] = warm[name][f].to(dtype)
            for pname, value in other.get(name, {}).items():
                pnames = [p.name for p in CATALOG[name].params]
                x0[b, sl.start + pnames.index(pname)] = value
    one_stroke = n_strokes == 1
    writes = held[fold_of] if one_stroke else ~held[fold_of]  # (B, S) training strokes
    row_mask = train.to(dtype)[fold_of].reshape(len(rows), -1)  # (B, H W)
    prior = math.sqrt(cfg.prior)

    def residual(x: Tensor, index: Tensor) -> Tensor:
        # a few problems at a time: the rasteriser's windows of many strokes are large
        ink = torch.cat(
            [
                render(scene, layout, xc, active[ic], writes[ic])
                for xc, ic in zip(x.split(CHUNK), index.split(CHUNK), strict=True)
            ]
        ).reshape(len(index), -1)
        r_img = (ink - observed.reshape(1, -1)) * row_mask[index]
        r_prior = prior * (x - identity.to(x)) / scale.to(x) * active[index].to(x)
        return torch.cat((r_img, r_prior), dim=1)

    x, info = solve_params(residual, x0, active, layout, cfg)
    cost = info.cost[:, -1]
    best = {}
    for b, (h, f, _) in enumerate(rows):
        if (h, f) not in best or cost[b] < cost[best[h, f]]:
            best[h, f] = b
    keep = torch.tensor(list(best.values()))  # (hypothesis, fold) order
    x, active, fold_of = x[keep], active[keep], fold_of[keep]
    rows = list(best)
    with torch.no_grad():
        scored = torch.cat(
            [
                render(scene, layout, xc, active[ic], held[fold_of[ic]])
                for xc, ic in zip(x.split(CHUNK), torch.arange(len(rows)).split(CHUNK), strict=True)
            ]
        )
        before = render(scene, layout, identity.to(dtype)[None])[0]
        mean = torch.stack(
            [
                x[fold_of.new_tensor([b for b, (hh, _) in enumerate(rows) if hh == h])].mean(0)
                for h in range(len(hypotheses))
            ]
        )
        whole = render(scene, layout, mean, torch.stack([layout.mask(h) for h in hypotheses]))
    test_f = test.to(dtype)
    base = float((((before - observed) ** 2)[None] * test_f).sum())
    fits = []
    for h, names in enumerate(hypotheses):
        after = sum(
            float((((scored[b] - observed) ** 2) * test_f[f]).sum())
            for b, (hh, f) in enumerate(rows)
            if hh == h
        )
        params = {n: CATALOG[n].describe(layout.values(mean[h], n).tolist()) for n in names}
        mine = [b for b, (hh, _) in enumerate(rows) if hh == h]  # fold order
        fits.append(
            Fit(
                effects=tuple(names),
                params=params,
                heldout_before=base,
                heldout_after=after,
                iou_after=float(iou(whole[h], observed)),
                n_params=int(layout.mask(names).sum()),
                folds={n: layout.values(x[mine], n).detach() for n in names},
            )
        )
    return fits


def select_effects(
    scene: Scene,
    observed: Tensor,
    regions: Tensor,
    iou_registered: float,
    cfg: DiagnoseConfig,
    finer: Callable[[], tuple[Scene, Tensor, Tensor]] | None = None,
) -> dict:
    """Greedy selection of the effects that explain the gap, and the verdict.

    Args:
        scene: the model (diagnosis raster).
        observed: (H, W) registered observed ink on that raster.
        regions: (S, H, W) bool pixels each stroke owns.
        iou_registered: IoU of the registered scan with the simulation (eval raster).
        cfg: the diagnosis settings.
        finer: () -> (scene, observed, regions) on a raster twice as fine, for a close
            call between the two best single effects (None: no second look).
    Returns:
        ``{"verdict", "candidates": [Fit of each single effect], "rounds": [...],
        "close_call": the finer fits' dicts or None, "chosen": Fit or None, "reached":
        the set the greedy reached, the chosen one even below min_shrink (None within
        noise), "held_out": bool, "time_s"}``.
    """
    cfg.check()
    t0 = time.perf_counter()
    folds = fold_masks(regions, cfg.folds)
    names = list(cfg.candidates) or list(CATALOG)
    singles = fit_hypotheses(scene, observed, [(n,) for n in names], folds, cfg)
    rounds = [[_fit_dict(f) for f in singles]]
    ranked = sorted(singles, key=lambda f: f.score(cfg.param_penalty))
    best = ranked[0]
    within_noise = iou_registered >= cfg.none_iou and best.shrink < cfg.none_shrink
    close = None
    if (
        finer is not None
        and not within_noise
        and len(ranked) > 1
        and min(ranked[0].shrink, ranked[1].shrink) >= cfg.min_shrink
        and ranked[1].score(cfg.param_penalty) <= cfg.close_call * best.score(cfg.param_penalty)
    ):
        fine_scene, fine_observed, fine_regions = finer()
        pair = [f.effects for f in ranked[:2]]
        fine = fit_hypotheses(
            fine_scene, fine_observed, pair, fold_masks(fine_regions, cfg.folds), cfg
        )
        close = [_fit_dict(f) for f in fine]
        best = ranked[int(fine[1].score(cfg.param_penalty) < fine[0].score(cfg.param_penalty))]
    chosen = reached = None
    if not within_noise:
        # from the best single effect even below min_shrink: small effects may add up
        # (real writing); the verdict needs min_shrink of the set (below)
        chosen = best
        while len(chosen.effects) < min(cfg.max_effects, len(names)):
            # effects that on their own shrank the held-out gap by min_gain of what the
            # chosen ones leave (effects add about linearly), each round started from
            # the fits so far (the chosen effects' and each single one's)
            enough = cfg.min_gain * (1.0 - chosen.shrink)
            rest = [f for f in singles if f.effects[0] not in chosen.effects and f.shrink >= enough]
            if not rest:
                break
            warm = {f.effects[0]: f.folds[f.effects[0]] for f in rest} | chosen.folds
            # the chosen effects alone go on from their fit as well: a warm start has
            # the iterations of two rounds, and an added effect must beat that, not the
            # shorter fit (on 笔's arm, validation seed 10, tracking_lag's time scale
            # went on from 1.23 to 1.47, and a spurious thinning bleed took the credit)
            hypotheses = [chosen.effects] + [(*chosen.effects, *f.effects) for f in rest]
            refit, *tries = fit_hypotheses(scene, observed, hypotheses, folds, cfg, warm)
            rounds.append([_fit_dict(f) for f in (refit, *tries)])
            if refit.score(cfg.param_penalty) < chosen.score(cfg.param_penalty):
                chosen = refit
            nxt = min(tries, key=lambda f: f.score(cfg.param_penalty))
            gain = 1.0 - nxt.heldout_after / max(chosen.heldout_after, 1e-12)
            better = nxt.score(cfg.param_penalty) < chosen.score(cfg.param_penalty)
            if gain < cfg.min_gain or not better:
                break
            chosen = nxt
        reached = chosen
        if chosen.shrink < cfg.min_shrink:
            chosen = None
    if within_noise:
        verdict = {"primary": NONE, "effects": []}
    elif chosen is not None:
        verdict = {"primary": chosen.effects[0], "effects": list(chosen.effects)}
    else:
        verdict = {"primary": UNEXPLAINED, "effects": []}
    return {
        "verdict": verdict,
        "candidates": singles,
        "rounds": rounds,
        "close_call": close,
        "chosen": chosen,
        "reached": reached,
        "held_out": regions.shape[0] > 1,
        "time_s": time.perf_counter() - t0,
    }


def _fit_dict(fit: Fit) -> dict:
    d = asdict(fit)
    d.pop("folds")
    d["effects"] = list(fit.effects)
    d["heldout_shrink"] = fit.shrink
    return d
