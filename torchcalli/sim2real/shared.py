"""Effects shared across characters: one robot, brush and paper write every character.

:func:`fit_shared` fits one set of catalog effects over the scans of several
characters at once: one LM problem per character, fitted on the other characters'
scans and scored on that character's (held out by character), and one on all scans
for the shared values (``shared_effects.yaml``). The registration is each scan's
own and is never shared. :func:`shared_names` picks the effects from the scans' own
diagnoses, :func:`shared_verdicts` names them in a scan's verdict where they explain it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from torchcalli.effects import CATALOG
from torchcalli.errors import TorchcalliError
from torchcalli.sim2real.fit import CHUNK, NONE, DiagnoseConfig, solve_params
from torchcalli.sim2real.model import Layout, Scene, render

__all__ = ["fit_shared", "shared_names", "shared_verdicts"]


def fit_shared(
    scans: Sequence[tuple[str, Scene, Tensor]], names: Sequence[str], cfg: DiagnoseConfig
) -> dict:
    """Fit the named effects once over scans of several characters.

    Args:
        scans: (char, its model on the diagnosis raster, (H, W) registered observed ink
            there), several scans of a character allowed.
        names: the catalog effects to share (``registration`` is dropped).
        cfg: the diagnosis settings (``prior``, ``max_iters``).
    Returns:
        ``{"effects": [{"name", "params"}] fitted on all scans, "values": [(effect,
        values (k,))] for ``save_effects``, "heldout": [{"char", "gap_before",
        "gap_after", "shrink"}] each character's summed squared ink error without and
        with the effects fitted on the others, "scans": the same per scan, in the
        order given, "shrink": of their sum}``.
    Raises:
        TorchcalliError: scans of fewer than two characters, or no effect to share.
    """
    chars = list(dict.fromkeys(c for c, _, _ in scans))
    if len(chars) < 2:
        raise TorchcalliError("a shared fit needs scans of at least two characters")
    names = [n for n in names if n != "registration"]
    if not names:
        raise TorchcalliError("no effect to share: the registration is each scan's own")
    layout = Layout.of()
    dtype = torch.float64
    folds = [*chars, None]  # each character held out, then none
    train = torch.tensor([[c != held for c, _, _ in scans] for held in folds])
    active = layout.mask(names)[None].expand(len(folds), -1)
    identity, scale = layout.column("identity"), layout.column("scale")
    x0 = torch.where(active, layout.column("start"), identity).to(dtype)
    observed = [o.to(dtype).reshape(1, -1) for _, _, o in scans]
    prior = math.sqrt(cfg.prior)

    def ink(scene: Scene, x: Tensor, index: Tensor) -> Tensor:
        parts = zip(x.split(CHUNK), index.split(CHUNK), strict=True)
        return torch.cat([render(scene, layout, xc, active[ic]) for xc, ic in parts])

    def residual(x: Tensor, index: Tensor) -> Tensor:
        r = []
        for i, ((_, scene, _), obs) in enumerate(zip(scans, observed, strict=True)):
            trains = train[index, i]  # a scan is drawn only for the folds it trains
            r_scan = x.new_zeros(len(index), obs.shape[1])
            if trains.any():
                drawn = ink(scene, x[trains], index[trains]).reshape(-1, obs.shape[1])
                r_scan[trains] = drawn - obs
            r.append(r_scan)
        r.append(prior * (x - identity.to(x)) / scale.to(x) * active[index].to(x))
        return torch.cat(r, dim=1)

    x, _ = solve_params(residual, x0, active, layout, cfg)
    rows = []  # each scan without and with the effects fitted on the other characters
    with torch.no_grad():
        for (c, scene, _), obs in zip(scans, observed, strict=True):
            f = chars.index(c)
            both = torch.stack((identity.to(dtype), x[f]))
            mask = torch.stack((torch.zeros_like(active[f]), active[f]))
            before, after = (
                float(((im.reshape(1, -1) - obs) ** 2).sum())
                for im in render(scene, layout, both, mask)
            )
            rows.append({"char": c, "gap_before": before, "gap_after": after})
    for r in rows:
        r["shrink"] = _shrink(r["gap_before"], r["gap_after"])
    heldout = []
    for held in chars:
        before = sum(r["gap_before"] for r in rows if r["char"] == held)
        after = sum(r["gap_after"] for r in rows if r["char"] == held)
        heldout.append(
            {
                "char": held,
                "gap_before": before,
                "gap_after": after,
                "shrink": _shrink(before, after),
            }
        )
    values = [(CATALOG[n], layout.values(x[-1], n).detach()) for n in names]
    total_before = sum(h["gap_before"] for h in heldout)
    total_after = sum(h["gap_after"] for h in heldout)
    return {
        "effects": [{"name": e.name, "params": e.describe(v.tolist())} for e, v in values],
        "values": values,
        "heldout": heldout,
        "scans": rows,
        "shrink": _shrink(total_before, total_after),
    }


def _shrink(before: float, after: float) -> float:
    return 1.0 - after / before if before > 0 else 0.0


def shared_names(reports: Sequence[dict], cfg: DiagnoseConfig) -> list[str]:
    """The effects to share, picked from the scans' own diagnoses.

    Each catalog effect's held-out shrink is pooled over the scans (one minus its summed
    held-out error over the summed error without it, from each report's ``effects``);
    the best is taken, then each next one that shrinks by ``min_gain`` of what the best
    leaves, ``max_effects`` at most, as the greedy of one scan adds effects.

    Args:
        reports: each scan's ``diagnosis.json`` report.
        cfg: the diagnosis settings (``min_gain``, ``max_effects``).
    Returns:
        The effects, best first; empty where none shrinks the pooled held-out error.
    """
    pooled: dict[str, list[float]] = {}
    for report in reports:
        for e in report["effects"]:
            if e["name"] != "registration":
                sums = pooled.setdefault(e["name"], [0.0, 0.0])
                sums[0] += e["gap_before"]
                sums[1] += e["gap_after"]
    shrink = {n: _shrink(b, a) for n, (b, a) in pooled.items()}
    ranked = sorted((n for n in shrink if shrink[n] > 0), key=lambda n: -shrink[n])
    if not ranked:
        return []
    enough = cfg.min_gain * (1.0 - shrink[ranked[0]])
    return [ranked[0], *(n for n in ranked[1:] if shrink[n] >= enough)][: cfg.max_effects]


def shared_verdicts(rows: Sequence[dict], shared: dict, cfg: DiagnoseConfig) -> None:
    """Give each scan's row (``diagnosis.json``'s ``entries[].diagnoses``, in the order of
    ``shared["scans"]``) its shrink under the effects fitted on the other characters, and
    name those effects in its verdict where its own diagnosis named none beyond the
    registration and they shrink its registered error by ``min_shrink``: held out by
    character, a stricter test than the scan's own strokes (``verdict_by``: ``scan`` or
    ``shared``). A scan whose own verdict is ``none`` needs ``none_shrink``, as there."""
    names = [e["name"] for e in shared["effects"]]
    for row, held in zip(rows, shared["scans"], strict=True):
        row["shared_shrink"] = held["shrink"]
        row["verdict_by"] = "scan"
        own = row["verdict"]["effects"]
        enough = cfg.none_shrink if row["verdict"]["primary"] == NONE else cfg.min_shrink
        if held["shrink"] >= enough and not set(own) - {"registration"}:
            extra = ["registration"] if "registration" in own else []
            row["verdict"] = {"primary": names[0], "effects": names + extra}
            row["heldout_shrink"] = held["shrink"]
            row["verdict_by"] = "shared"
