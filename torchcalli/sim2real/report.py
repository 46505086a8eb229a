"""The diagnosis on disk: ``diagnosis.json``, ``report.md`` with its maps, ``effects.yaml``,
TensorBoard events. Written into a temporary folder and moved into place whole."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from torchcalli.effects import save_effects
from torchcalli.imaging import ink_to_gray
from torchcalli.io import atomic_dir
from torchcalli.sim2real.charts import stroke_error_chart, width_chart
from torchcalli.sim2real.gap import overlay_map

__all__ = ["FILES", "write_diagnosis", "markdown", "write_decomposition", "decomposition_chart"]

#: What a diagnosis folder holds.
#: The output kind of a diagnosis folder (its marker).
DIAGNOSIS = "diagnosis"

FILES = (
    "diagnosis.json",
    "report.md",
    "effects.yaml",
    "overlay.png",
    "overlay_fitted.png",
    "observed.png",
    "simulated.png",
    "fitted.png",
    "strokes.png",
    "widths.png",
)


def _png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def markdown(report: dict) -> str:
    """The human report of a ``diagnosis.json`` dict."""
    v, g, reg = report["verdict"], report["gap"], report["registration"]
    lines = [
        f"# Sim-to-real diagnosis: {report['char']}",
        "",
        f"**Verdict:** {v['primary']}"
        + (f" (effects: {', '.join(v['effects'])})" if v["effects"] else ""),
        "",
        "## The gap (the scan against the simulation)",
        "",
        f"- IoU {g['iou']:.3f}, pixel error (mean squared ink) {g['pixel_error']['mse']:.4f}, "
        f"contour distance {g['contour_mm']['mean']:.2f} mm mean, "
        f"{g['contour_mm']['p95']:.2f} mm p95",
        f"- ink missing {100 * g['missing_fraction']:.1f} % and extra "
        f"{100 * g['extra_fraction']:.1f} % of the simulated ink; the scan holds "
        f"{g['ink_ratio']:.2f} of it",
        f"- registration: shift ({reg['shift_mm'][0]:.2f}, {reg['shift_mm'][1]:.2f}) mm, "
        f"rotation {reg['rotation_deg']:.2f} deg, scale {reg['scale']:.4f}; IoU "
        f"{reg['iou_before']:.3f} before, {reg['iou_after']:.3f} after; "
        + (
            "applied: the page was off"
            if reg["significant"]
            else "not applied: within what differently written ink gives"
        ),
    ]
    dec = report.get("decomposition")
    if dec is not None:
        lines.append(
            f"- taken apart (fraction of the simulated ink): gap {dec['gap']:.3f} = registration "
            f"{dec['registration']:.3f} + systematic {dec['systematic']:.3f}"
            + ("" if dec["random"] is None else f" + random {dec['random']:.3f}")
            + ("" if dec["measurement"] is None else f" + measurement {dec['measurement']:.3f}")
            + (
                " (one scan: the systematic part holds the random and measurement parts)"
                if dec["random"] is None
                else ""
            )
        )
    lines += [
        "",
        "![overlay](overlay.png) ![strokes](strokes.png)",
        "",
        "Overlay: black where both have ink, green where the scan has ink the simulation "
        "lacks, red where the simulation's ink is missing from the scan.",
        "",
        "## Which effect (held-out strokes)",
        "",
        "| effect | parameters | held-out gap before | after | shrink | IoU after |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for e in report["effects"]:
        params = ", ".join(f"{k} {val:.3g}" for k, val in e["params"].items())
        lines.append(
            f"| {e['name']} | {params} | {e['gap_before']:.1f} | {e['gap_after']:.1f} | "
            f"{100 * e['heldout_shrink']:.0f} % | {e['iou_after']:.3f} |"
        )
    chosen = report["chosen"]
    lines += [
        "",
        "Each effect is fitted on half of the strokes and scored on the others "
        "(summed squared ink error on the pixels the held-out strokes own).",
    ]
    if not report["held_out"]:
        lines.append("A one-stroke character: fitted and scored on the same stroke.")
    if chosen:
        lines += [
            "",
            f"**Chosen:** {', '.join(chosen['effects'])}: the held-out gap shrinks by "
            f"{100 * chosen['heldout_shrink']:.0f} %, IoU {chosen['iou_after']:.3f} with the "
            "effects in the model.",
            "",
            "![fitted overlay](overlay_fitted.png)",
            "",
            "Plan for them: `python scripts/optimize.py char=... "
            "sim2real.effects=<this folder>/effects.yaml`.",
        ]
    reached = report.get("reached")
    if reached and not chosen:
        lines += [
            "",
            f"**Short of a verdict:** {', '.join(reached['effects'])} shrink the held-out gap "
            f"by {100 * reached['heldout_shrink']:.0f} %, under the "
            f"{100 * report['settings']['min_shrink']:.0f} % a verdict needs.",
        ]
    given = report.get("given_effects")
    if given:
        names = ", ".join(e["name"] for e in given["effects"]) or "none carried over"
        lines += [
            "",
            f"**Given effects** ({names}), applied unchanged: the registered gap "
            f"{given['gap_before']:.1f} -> {given['gap_after']:.1f} "
            f"({100 * given['shrink']:.0f} % shrink), IoU {given['iou_before']:.3f} -> "
            f"{given['iou_after']:.3f}.",
        ]
    lines += [
        "",
        "## Where, per stroke",
        "",
        "| stroke | IoU | missing | extra | contour mm | width obs/sim | worst part |",
        "|---:|---:|---:|---:|---:|---:|---|",
    ]
    for st in report["where"]:
        parts = {k: p for k, p in st["parts"].items() if p.get("iou") is not None}
        worst = min(parts, key=lambda k: parts[k]["iou"]) if parts else "-"
        lines.append(
            f"| {st['index'] + 1} | {_fmt(st['iou'])} | {_fmt(st['missing_fraction'])} | "
            f"{_fmt(st['extra_fraction'])} | {_fmt(st['contour_mm']['mean'])} | "
            f"{_fmt(st['width_ratio'])} | {worst} |"
        )
    lines += ["", "![widths](widths.png)", ""]
    return "\n".join(lines)


def write_diagnosis(
    out_dir: str | Path, diagnosis, tensorboard: bool = True, key: str | None = None
) -> Path:
    """Write a :class:`~torchcalli.sim2real.diagnose.Diagnosis` into ``out_dir`` (whole or not).

    ``out_dir`` must be new, empty or an earlier diagnosis (:func:`~torchcalli.io.check_output_dir`;
    ``key`` names it in the error).
    """

    def fill(tmp: Path) -> None:
        report = diagnosis.report
        (tmp / "diagnosis.json").write_text(
            json.dumps(report, indent=1, ensure_ascii=False), encoding="utf-8"
        )
        (tmp / "report.md").write_text(markdown(report), encoding="utf-8")
        (tmp / "effects.yaml").write_text(save_effects(diagnosis.effects), encoding="utf-8")
        small = diagnosis.observed_small
        _png(tmp / "overlay.png", overlay_map(diagnosis.aligned, diagnosis.simulated))
        _png(tmp / "overlay_fitted.png", overlay_map(small, diagnosis.fitted))
        _png(tmp / "observed.png", ink_to_gray(diagnosis.aligned))
        _png(tmp / "simulated.png", ink_to_gray(diagnosis.simulated))
        _png(tmp / "fitted.png", ink_to_gray(diagnosis.fitted))
        _png(tmp / "strokes.png", stroke_error_chart(diagnosis.gap))
        _png(tmp / "widths.png", width_chart(diagnosis.gap))
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(log_dir=str(tmp / "tensorboard"))
            try:
                for e in report["effects"]:
                    writer.add_scalar(f"heldout_shrink/{e['name']}", e["heldout_shrink"], 0)
                    writer.add_scalar(f"heldout_gap/{e['name']}", e["gap_after"], 0)
                writer.add_scalar("gap/iou", report["gap"]["iou"], 0)
                writer.add_scalar("gap/contour_mm", report["gap"]["contour_mm"]["mean"], 0)
                for name in ("overlay", "overlay_fitted"):
                    img = cv2.imread(str(tmp / f"{name}.png"))[:, :, ::-1].copy()
                    writer.add_image(f"diagnosis/{name}", img, 0, dataformats="HWC")
            finally:
                writer.close()

    return atomic_dir(out_dir, fill, DIAGNOSIS, key)


def _label(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.4) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


_PART_COLOURS = {  # BGR
    "registration": (160, 160, 160),
    "systematic": (200, 120, 0),
    "random": (0, 140, 255),
    "measurement": (0, 170, 0),
}


def decomposition_chart(rows: list[dict], width: int = 640) -> np.ndarray:
    """One bar per entry, the gap split into its parts: (H, width, 3) uint8 BGR.

    A negative part (registering made it worse) is drawn as nothing; the bar's
    end marks the gap.
    """
    from torchcalli.sim2real.decompose import PARTS

    left, right, top, row_h = 120, 20, 40, 34
    img = np.full((top + row_h * len(rows) + 40, width, 3), 255, np.uint8)
    gmax = max([r["decomposition"]["gap"] for r in rows] + [1e-9])
    scale = (width - left - right) / gmax
    _label(img, "the gap (fraction of the simulated ink), taken apart", (8, 18), 0.45)
    x = 8
    for name, colour in _PART_COLOURS.items():
        cv2.rectangle(img, (x, 26), (x + 10, 34), colour, -1)
        _label(img, name, (x + 14, 34), 0.38)
        x += 24 + 8 * len(name)
    for i, r in enumerate(rows):
        dec, y = r["decomposition"], top + 8 + i * row_h
        _label(img, r["name"][:16], (6, y + 16), 0.4)
        x = float(left)
        for part in PARTS:
            v = dec[part]
            if v is None or v <= 0:
                continue
            cv2.rectangle(
                img, (round(x), y), (round(x + v * scale), y + 20), _PART_COLOURS[part], -1
            )
            x += v * scale
        end = round(left + dec["gap"] * scale)
        cv2.line(img, (end, y - 3), (end, y + 23), (0, 0, 0), 1)
        _label(img, f"{dec['gap']:.3f}", (min(end + 4, width - 44), y + 34), 0.33)
    return img


def _part(dec: dict, key: str) -> str:
    v, share = dec[key], dec["shares"][key]
    if v is None:
        return "-"
    return f"{v:.3f}" if share is None else f"{v:.3f} ({100 * share:.0f} %)"


def _verdict(d: dict) -> str:
    """``primary`` or ``effect+effect (shrink %)`` of one scan's diagnosis row; short of a
    verdict, the set the selection reached and its shrink."""
    effects = [e for e in d["verdict"]["effects"] if e != "registration"]
    if not effects:
        reached = d.get("reached")
        if not reached:
            return d["verdict"]["primary"]
        short = "+".join(reached["effects"])
        return f"{d['verdict']['primary']} (short: {short} {100 * reached['heldout_shrink']:.0f} %)"
    shrink = d.get("heldout_shrink")
    by = ", fitted on the other characters" if d.get("verdict_by") == "shared" else ""
    tail = "" if shrink is None else f" ({100 * shrink:.0f} %{by})"
    extra = " + registration" if "registration" in d["verdict"]["effects"] else ""
    return "+".join(effects) + extra + tail


def write_decomposition(folder: Path, summary: dict) -> None:
    """Write the top of a several-scan diagnosis into ``folder``: ``diagnosis.json``,
    ``report.md`` (one table, one figure) and ``decomposition.png``."""
    (folder / "diagnosis.json").write_text(
        json.dumps(summary, indent=1, ensure_ascii=False), encoding="utf-8"
    )
    rows = summary["entries"]
    _png(folder / "decomposition.png", decomposition_chart(rows))
    lines = [
        "# Sim-to-real diagnosis: the gap taken apart",
        "",
        "Disagreement d = pixels inked in one image only, as a fraction of the simulated "
        "ink; the parts add up to the gap (`torchcalli/sim2real/decompose.py` defines them).",
        "",
        "| entry | char | scans | sheets | gap | registration | systematic | random | "
        "measurement | ceiling IoU | verdicts | shared effects |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        dec = r["decomposition"]
        verdicts = "; ".join(_verdict(d) for d in r["diagnoses"]) or "-"
        shared_shrinks = "; ".join(
            f"{100 * d['shared_shrink']:.0f} %" for d in r["diagnoses"] if "shared_shrink" in d
        )
        lines.append(
            f"| {r['name']} | {r['char']} | {len(r['observed'])} | {dec['sheets']} | "
            f"{dec['gap']:.3f} | "
            + " | ".join(_part(dec, k) for k in _PART_COLOURS)
            + f" | {_fmt(dec['ceiling_iou'])} | {verdicts} | {shared_shrinks or '-'} |"
        )
    lines += [
        "",
        "![decomposition](decomposition.png)",
        "",
        "A part these scans cannot tell is '-' and stays in the part before it. Each scan's "
        "own diagnosis is in its entry's folder (`diagnosis-*/report.md`); a verdict's "
        "percentage is its held-out shrink; `short:` the effects that shrink it by less than "
        "a verdict needs; a verdict fitted on the other characters names the shared effects "
        "where the scan's own names none beyond the registration.",
        "",
    ]
    shared = summary.get("shared")
    if shared:
        held = ", ".join(
            f"{h['char']} {h['gap_before']:.1f} -> {h['gap_after']:.1f} ({100 * h['shrink']:.0f} %)"
            for h in shared["heldout"]
        )
        lines += [
            f"**Shared effects** ({', '.join(e['name'] for e in shared['effects'])}), fitted "
            f"once over all scans (`shared_effects.yaml`); each character's summed squared "
            f"ink error without and with them fitted on the others: {held} (per scan in "
            "the table's last column).",
            "",
        ]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")
