"""The gap of several scans taken apart: registration, systematic, random, measurement.

A trajectory written E times and scanned gives N >= E scans (a sheet scanned
twice is a *rescan*). Every measure here is the disagreement of two inks::

    d(A, B) = |(A > 0.5) xor (B > 0.5)| / |S > 0.5|

the pixels inked in one and not the other, as a fraction of the simulated ink S
(the missing plus the extra fraction of :func:`~torchcalli.sim2real.gap.gap`).
For binary masks d is the squared difference, so noise theory applies: two
independent draws of one ink differ by twice its variance about their mean.

The parts of an entry (:func:`decompose`), all in units of d, sum exactly to the gap:

- ``gap`` = mean over scans of d(scan_i, S), each scan as it lies on the canvas;
- ``registration`` = ``gap`` - ``registered_gap``, where ``registered_gap`` is the
  same mean after registering each scan (what aligning the page removed);
- ``spread`` = half the mean d over pairs of scans of different sheets: the
  variance of one scan about the mean the robot would write if it wrote forever;
- ``measurement`` = half the mean d over the rescan pairs (two scans of one sheet);
- ``random`` = ``spread`` - ``measurement``: what changes execution to execution;
- ``systematic`` = ``registered_gap`` - ``spread``: the registered mean of the
  executions against S with the finite-sample noise of that mean taken out
  (``|mean_i - S|^2 - var / (E - 1)``, the unbiased estimate of a squared bias).

A part these scans cannot tell (``random`` from one sheet, ``measurement`` without
rescans) is None and stays in the part named before it (``systematic``,
``random``). ``ceiling_iou``: the IoU, held out, of the best deterministic
prediction, the per-pixel mean of the other sheets' registered ink, against each
scan: a model cannot predict the random part of an execution it has not seen.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchcalli.errors import TorchcalliError
from torchcalli.optimize.metrics import iou
from torchcalli.sim2real.gap import width_response
from torchcalli.sim2real.registration import Registration, register
from torchcalli.sim2real.scan import load_scan, resample

__all__ = [
    "PARTS",
    "Decomposition",
    "Entry",
    "disagreement",
    "decompose",
    "register_scans",
    "read_entries",
    "make_entry",
    "Prepared",
    "prepare",
]

#: The parts of the gap, in the order they are taken off.
PARTS = ("registration", "systematic", "random", "measurement")


def disagreement(a: np.ndarray, b: np.ndarray, area: float) -> float:
    """d(A, B): pixels inked (> 0.5) in one of ``a``, ``b`` (P, P) only, over ``area`` px."""
    return float(np.count_nonzero((a > 0.5) != (b > 0.5))) / area


@dataclass(frozen=True)
class Decomposition:
    """The gap of one entry's scans and its parts, in units of :func:`disagreement`.

    Attributes:
        gap: mean d(scan, simulation) before registering.
        registered_gap: the same after registering.
        registration, systematic, random, measurement: the parts; they sum to
            ``gap`` (None: not measurable from these scans, counted in the part before).
        ceiling_iou: held-out IoU of the mean of the other sheets (None: one sheet).
        scans: per scan ``{"sheet", "gap", "registered_gap"}``.
        sheets: number of executions E.
    """

    gap: float
    registered_gap: float
    registration: float
    systematic: float
    random: float | None
    measurement: float | None
    ceiling_iou: float | None
    scans: tuple
    sheets: int

    def shares(self) -> dict[str, float | None]:
        """Each part as a fraction of ``gap`` (they sum to 1); None where it is unknown or
        there is no gap to share (plain JSON: never NaN)."""
        return {
            k: None if getattr(self, k) is None or self.gap <= 0 else getattr(self, k) / self.gap
            for k in PARTS
        }

    def to_dict(self) -> dict:
        """The ``decomposition`` entry of ``diagnosis.json``."""
        return {
            "unit": "pixels inked in one image only, as a fraction of the simulated ink",
            "gap": self.gap,
            "registered_gap": self.registered_gap,
            **{k: getattr(self, k) for k in PARTS},
            "shares": self.shares(),
            "ceiling_iou": self.ceiling_iou,
            "sheets": self.sheets,
            "scans": list(self.scans),
        }


def decompose(
    simulated: np.ndarray,
    raw: np.ndarray,
    registered: np.ndarray,
    sheet: Sequence[int],
    rescans: np.ndarray | None = None,
) -> Decomposition:
    """Split the gap of an entry's scans into its parts (see the module docstring).

    Args:
        simulated: (P, P) simulated ink in [0, 1].
        raw: (N, P, P) each scan's ink on the canvas before registration.
        registered: (N, P, P) the same scans registered onto ``simulated``.
        sheet: (N,) the execution (sheet) index of each scan; equal for rescans.
        rescans: (R, 2, P, P) registered ink of pairs of scans of one sheet, or None.
    Returns:
        :class:`Decomposition`.
    """
    sheet = np.asarray(sheet)
    n = len(registered)
    if raw.shape != registered.shape or raw.shape[1:] != simulated.shape or len(sheet) != n:
        raise TorchcalliError(
            f"raw {raw.shape} and registered {registered.shape} must be (N, P, P) with "
            f"simulated {simulated.shape} (P, P) and one sheet index per scan ({len(sheet)})"
        )
    area = float(np.count_nonzero(simulated > 0.5))
    if area == 0:
        raise TorchcalliError("the simulation has no ink > 0.5: nothing to compare against")
    gaps_raw = [disagreement(x, simulated, area) for x in raw]
    gaps = [disagreement(x, simulated, area) for x in registered]
    gap, registered_gap = float(np.mean(gaps_raw)), float(np.mean(gaps))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if sheet[i] != sheet[j]]
    spread = (
        0.5 * float(np.mean([disagreement(registered[i], registered[j], area) for i, j in pairs]))
        if pairs
        else None
    )
    measurement = None
    if rescans is not None and len(rescans):
        measurement = 0.5 * float(np.mean([disagreement(a, b, area) for a, b in rescans]))
    if spread is None:
        systematic, random, measurement = registered_gap, None, None
    else:
        systematic = registered_gap - spread
        random = spread - (measurement or 0.0)
    return Decomposition(
        gap=gap,
        registered_gap=registered_gap,
        registration=gap - registered_gap,
        systematic=systematic,
        random=random,
        measurement=measurement,
        ceiling_iou=_ceiling(registered, sheet),
        scans=tuple(
            {"sheet": int(s), "gap": a, "registered_gap": b}
            for s, a, b in zip(sheet, gaps_raw, gaps, strict=True)
        ),
        sheets=len(set(sheet.tolist())),
    )


def _ceiling(registered: np.ndarray, sheet: np.ndarray) -> float | None:
    """Mean over scans of the IoU of the other sheets' mean ink (> 0.5) with the scan."""
    ids = sorted(set(sheet.tolist()))
    if len(ids) < 2:
        return None
    means = {s: registered[sheet == s].mean(0) for s in ids}  # a sheet's scans, averaged
    scores = []
    for x, s in zip(registered, sheet, strict=True):
        prediction = np.mean([means[o] for o in ids if o != s], axis=0)
        scores.append(float(iou(torch.from_numpy(prediction), torch.from_numpy(x))))
    return float(np.mean(scores))


def register_scans(
    scans: Sequence[np.ndarray],
    simulated: np.ndarray,
    size_mm: float,
    character: str | None = None,
    names: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[Registration]]:
    """Each scan on the canvas as it lies and registered, as the diagnosis reads it.

    The ink is stretched so that solid ink reads 1 (:func:`~torchcalli.sim2real.diagnose.contrast`),
    and a transform within :data:`~torchcalli.sim2real.diagnose.SIGNIFICANT` is not applied:
    aligning differently written ink moves it that much, which stays in the gap.

    Args:
        scans: N (H, W) ink in [0, 1] (:func:`~torchcalli.sim2real.scan.load_scan`).
        simulated: (P, P) simulated ink in [0, 1].
        size_mm: side of the character box, mm.
        character: the character's name, for a failed registration's message.
        names: N names of the scans (file paths) for the messages.
    Returns:
        raw (N, P, P), registered (N, P, P), and the N registrations.
    Raises:
        TorchcalliError: a scan does not register onto the simulation (one line naming it).
    """
    from torchcalli.sim2real.diagnose import contrast, significant

    p = simulated.shape[0]
    raw, registered, regs = [], [], []
    for k, scan in enumerate(scans):
        try:
            reg = register(scan, simulated, size_mm, character=character)
        except TorchcalliError as exc:
            name = names[k] if names is not None else f"scan {k}"
            raise TorchcalliError(f"{name}: {exc}") from None
        flat = contrast(resample(np.asarray(scan, dtype=np.float64), p), simulated)
        raw.append(flat)
        registered.append(contrast(reg.aligned, simulated) if significant(reg) else flat)
        regs.append(reg)
    return np.stack(raw), np.stack(registered), regs


# --------------------------------------------------------------------------- SCANS.yaml


@dataclass(frozen=True)
class Entry:
    """One trajectory of ``SCANS.yaml``: its character, its simulation and its scans.

    Attributes:
        char: the character written.
        simulated: the simulation's image (the second form of ``diagnose.py``), or None.
        run_dir: the run directory whose simulation it is (the first form), or None.
        observed: scans of the executions, one per sheet unless a rescan pairs two.
        rescans: pairs of scans of one sheet (their files may be among ``observed``).
        name: folder name of the entry in the output.
    """

    char: str
    simulated: Path | None
    run_dir: Path | None
    observed: tuple[Path, ...]
    rescans: tuple[tuple[Path, Path], ...] = ()
    name: str = ""

    def sheets(self) -> list[int]:
        """(N,) the sheet of each observed scan, numbered in order: rescans share one."""
        parent: dict[Path, Path] = {}

        def root(p: Path) -> Path:
            while parent.get(p, p) != p:
                p = parent[p]
            return p

        for a, b in self.rescans:
            if root(a) != root(b):
                parent[root(b)] = root(a)
        roots = [root(p) for p in self.observed]
        order = list(dict.fromkeys(roots))
        return [order.index(r) for r in roots]

    def check(self) -> Entry:
        """Refuse what cannot be decomposed (one line naming the entry)."""
        if self.rescans and len(set(self.sheets())) < 2:
            raise TorchcalliError(
                f"entry {self.name}: rescans need observed scans of at least two executions "
                "(one sheet has no execution-to-execution part to set them against)"
            )
        if len(set(self.observed)) != len(self.observed):
            raise TorchcalliError(f"entry {self.name}: a scan is listed twice in observed")
        for a, b in self.rescans:
            if a == b:
                raise TorchcalliError(f"entry {self.name}: rescan pair {a} twice: give two scans")
        return self


def _paths(value: object, base: Path, what: str) -> tuple[Path, ...]:
    items = [value] if isinstance(value, (str, Path)) else value
    if not isinstance(items, (list, tuple)) or not items:
        raise TorchcalliError(f"{what} must be a path or a list of paths, got {value!r}")
    out = []
    for item in items:
        if not isinstance(item, (str, Path)) or not str(item):
            raise TorchcalliError(f"{what} must be paths, got {item!r}")
        p = Path(item).expanduser()
        out.append((p if p.is_absolute() else base / p).absolute())
    return tuple(out)


def make_entry(item: object, base: Path, index: int) -> Entry:
    """An :class:`Entry` from one mapping of ``SCANS.yaml`` (paths relative to ``base``)."""
    label = f"entry {index + 1}"
    if not isinstance(item, dict):
        raise TorchcalliError(f"{label} must be a mapping (char: ..., observed: ...)")
    known = {"char", "simulated", "run_dir", "observed", "rescans", "name"}
    if set(item) - known:
        raise TorchcalliError(
            f"{label}: unknown key {sorted(set(item) - known)[0]!r}: use {', '.join(sorted(known))}"
        )
    char = item.get("char")
    if not isinstance(char, str) or len(char) != 1:
        raise TorchcalliError(f"{label} needs char: the one character written, got {char!r}")
    if ("simulated" in item) == ("run_dir" in item):
        raise TorchcalliError(f"{label} ({char}) needs either simulated: SIM.png or run_dir: DIR")
    if "observed" not in item:
        raise TorchcalliError(f"{label} ({char}) needs observed: a scan or a list of scans")
    observed = _paths(item["observed"], base, f"{label} observed")
    rescans = []
    for pair in item.get("rescans") or []:
        pair = _paths(pair, base, f"{label} rescans")
        if len(pair) != 2:
            raise TorchcalliError(f"{label} rescans must be pairs [A, B] of scans of one sheet")
        rescans.append(pair)
    sim = item.get("simulated")
    run = item.get("run_dir")
    # the default folder: its number and first scan's name in plain letters
    name = item.get("name") or f"{index + 1:02d}-" + re.sub(
        r"[^A-Za-z0-9_.-]", "_", observed[0].stem
    )
    from torchcalli.io import check_name

    return Entry(
        char=char,
        simulated=_paths(sim, base, f"{label} simulated")[0] if sim is not None else None,
        run_dir=_paths(run, base, f"{label} run_dir")[0] if run is not None else None,
        observed=observed,
        rescans=tuple(rescans),
        name=check_name(name, f"{label} name"),
    ).check()


def read_entries(path: str | Path) -> list[Entry]:
    """The entries of a ``SCANS.yaml``: ``entries: [{char, simulated | run_dir, observed,
    rescans?, name?}]``, paths relative to the file's folder."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TorchcalliError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        why = " ".join(str(exc).split())
        raise TorchcalliError(f"{path} is not valid YAML: {why}") from None
    if not isinstance(data, dict) or not isinstance(data.get("entries"), list):
        raise TorchcalliError(
            f"{path} must hold 'entries: [{{char: ..., simulated: SIM.png, observed: [...]}}]'"
        )
    if not data["entries"]:
        raise TorchcalliError(f"{path} lists no entries")
    entries = [
        make_entry(item, path.parent.absolute(), i) for i, item in enumerate(data["entries"])
    ]
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise TorchcalliError(f"{path}: two entries have one name: give each its own name: ...")
    return entries


@dataclass(frozen=True, eq=False)
class Prepared:
    """An entry read, checked and registered: what its outputs are made of.

    Attributes:
        entry: the :class:`Entry`.
        scans: its observed scans, (H, W) ink each.
        simulated: (P, P) the simulation the scans are decomposed against.
        source: the simulation's (H, W) image (``simulated:``) or (result, app) (``run_dir:``).
        decomposition: the :class:`Decomposition` of its scans.
        registrations: one per observed scan.
    """

    entry: Entry
    scans: tuple
    simulated: np.ndarray
    source: object
    decomposition: Decomposition
    registrations: tuple

    def run(self):
        """(result, app, character) to diagnose the scans with: the run's, or one recovered
        from the simulation (:func:`~torchcalli.sim2real.diagnose.recover_trajectory`)."""
        if self.entry.run_dir is not None:
            result, app = self.source
            return result, app, None
        from torchcalli.chars import load_character
        from torchcalli.config import AppConfig
        from torchcalli.sim2real.diagnose import recover_trajectory

        character = load_character(self.entry.char)
        app = AppConfig(char=character.char, tensorboard=False)
        return (*recover_trajectory(character, self.source, app)[:1], app, character)

    def folders(self) -> list[str]:
        """The diagnosis folder of each observed scan, inside the entry's folder."""
        return [f"diagnosis-{k + 1:02d}-{p.stem}" for k, p in enumerate(self.entry.observed)]

    def summary(self, reports: Sequence[tuple[Path, dict]] = ()) -> dict:
        """The entry's row of the top ``diagnosis.json``; ``reports``: (scan, its diagnosis)."""
        e = self.entry
        where_ = {"simulated": str(e.simulated)} if e.simulated else {"run_dir": str(e.run_dir)}
        return {
            "name": e.name,
            "char": e.char,
            **where_,
            "observed": [str(p) for p in e.observed],
            "rescans": [[str(a), str(b)] for a, b in e.rescans],
            "decomposition": self.decomposition.to_dict(),
            "registration": [r.to_dict() for r in self.registrations],
            "strokes": _strokes_row([report for _, report in reports]),
            "diagnoses": [
                {
                    "observed": str(path),
                    "folder": f"{e.name}/{folder}",
                    "verdict": report["verdict"],
                    "iou": report["gap"]["iou"],
                    "heldout_shrink": (report.get("chosen") or {}).get("heldout_shrink"),
                    "reached": _reached_row(report.get("reached")),
                    "given_effects": _given_row(report.get("given_effects")),
                }
                for folder, (path, report) in zip(self.folders(), reports, strict=False)
            ],
        }


def _strokes_row(reports: Sequence[dict]) -> dict | None:
    """Where the entry's scans differ, stroke by stroke, pooled over its scans: the median
    late start and short end (mm) and the width response (None without diagnoses)."""
    rows = [st for report in reports for st in report["where"]]
    if not rows:
        return None

    def median(key: str) -> float | None:
        values = [st[key] for st in rows if st[key] is not None]
        return float(np.median(values)) if values else None

    return {
        "start_late_mm": median("start_late_mm"),
        "end_short_mm": median("end_short_mm"),
        "width_response": width_response(rows),
    }


def _reached_row(reached: dict | None) -> dict | None:
    return None if reached is None else {k: reached[k] for k in ("effects", "heldout_shrink")}


def _given_row(given: dict | None) -> dict | None:
    return None if given is None else {k: given[k] for k in ("gap_before", "gap_after", "shrink")}


def prepare(entry: Entry) -> Prepared:
    """Read an entry's scans and simulation, check them and decompose the gap.

    Raises:
        TorchcalliError: a file is unreadable or no scan, the scans differ in size, the
            run is of another character, or a scan does not register onto the simulation.
    """
    from torchcalli.config import AppConfig

    files = list(dict.fromkeys([*entry.observed, *(p for pair in entry.rescans for p in pair)]))
    images = {p: load_scan(p) for p in files}
    first = files[0]
    for p in files[1:]:
        if images[p].shape != images[first].shape:
            (h0, w0), (h, w) = images[first].shape, images[p].shape
            raise TorchcalliError(
                f"entry {entry.name}: the scans of one trajectory must share one size: {first} "
                f"is {w0} x {h0} px, {p} is {w} x {h} px (scans of another character or scanner?)"
            )
    if entry.run_dir is not None:
        from torchcalli.pipeline import load_run
        from torchcalli.sim2real.diagnose import simulated_ink

        result, app = load_run(entry.run_dir)
        if result.char != entry.char:
            raise TorchcalliError(
                f"entry {entry.name}: char {entry.char} but {entry.run_dir} holds a run of "
                f"{result.char}"
            )
        source, simulated = (result, app), simulated_ink(result, app)[1]
    else:
        from torchcalli.chars import load_character

        load_character(entry.char)  # an unknown character fails now, not after the others
        app = AppConfig(char=entry.char)
        source = load_scan(entry.simulated)
        simulated = resample(source, int(app.canvas.eval_pixels))
    raw, registered, regs = register_scans(
        [images[p] for p in files],
        simulated,
        float(app.canvas.size_mm),
        entry.char,
        [str(p) for p in files],
    )
    n = len(entry.observed)
    index = {p: k for k, p in enumerate(files)}
    rescans = (
        np.stack([registered[[index[a], index[b]]] for a, b in entry.rescans])
        if entry.rescans
        else None
    )
    decomposition = decompose(simulated, raw[:n], registered[:n], entry.sheets(), rescans)
    return Prepared(
        entry=entry,
        scans=tuple(images[p] for p in entry.observed),
        simulated=simulated,
        source=source,
        decomposition=decomposition,
        registrations=tuple(regs[:n]),
    )
