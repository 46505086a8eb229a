"""Effects shared across characters: one robot, brush and paper write every character.

:func:`fit_shared` fits one set of catalog effects over the scans of several
characters at once: one LM problem per character, fitted on the other characters'
scans and scored on that character's (held out by character), and one on all scans
for the shared values (``shared_effects.yaml``). The registration is each scan's
own and is never shared.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from torchcalli.effects import CATALOG
from torchcalli.errors import TorchcalliError
from torchcalli.sim2real.fit import CHUNK, DiagnoseConfig, solve_params
from torchcalli.sim2real.model import Layout, Scene, render

__all__ = ["fit_shared"]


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
    train = torch.tensor([[c != held for c, _, _ in scans] for held in folds], dtype=dtype)
    active = layout.mask(names)[None].expand(len(folds), -1)
    identity, scale = layout.column("identity"), layout.column("scale")
    x0 = torch.where(active, layout.column("start"), identity).to(dtype)
    observed = [o.to(dtype).reshape(1, -1) for _, _, o in scans]
    prior = math.sqrt(cfg.prior)

    def ink(scene: Scene, x: Tensor, index: Tensor) -> Tensor:
        parts = zip(x.split(CHUNK), index.split(CHUNK), strict=True)
        return torch.cat([render(scene, layout, xc, active[ic]) for xc, ic in parts])

    def residual(x: Tensor, index: Tensor) -> Tensor:
        r = [
            (ink(scene, x, index).reshape(len(index), -1) - obs) * train[index, i, None]
            for i, ((_, scene, _), obs) in enumerate(zip(scans, observed, strict=True))
        ]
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
