"""Effects shared across characters: fitted on some characters, they improve another."""

from __future__ import annotations

import json

import cv2
import pytest
import torch

from tests.conftest import twin, unsolved_run
from tests.test_sim2real_diagnose import app, script
from torchcalli.chars import load_character
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import initial_result, setup
from torchcalli.sim2real.diagnose import diagnose, given_gap, observed_ink
from torchcalli.sim2real.fit import DiagnoseConfig
from torchcalli.sim2real.shared import fit_shared, shared_names, shared_verdicts
from torchcalli.twin import write_twin

CHARS = ("大", "口", "山")
#: One sheet for every character: 1 mm lower than calibrated (the twin's, not the catalog's).
LOW_SHEET = {"height_mm": -1.0}


@pytest.fixture(scope="module")
def scans():
    cfg = app()
    world = twin(placement=LOW_SHEET)
    settings = DiagnoseConfig(candidates=["height_offset"])
    out = []
    for char in CHARS:
        result = initial_result(load_character(char), setup(cfg))
        scan = write_twin(result, world, cfg, seed=len(out))
        d = diagnose(result, cfg, observed_ink(scan.observed), settings)
        out.append((char, d.scene, torch.from_numpy(d.observed_small)))
    return out


def test_fitted_on_two_characters_the_sheet_improves_the_third(scans):
    shared = fit_shared(scans, ["height_offset", "registration"], DiagnoseConfig())
    assert [e["name"] for e in shared["effects"]] == ["height_offset"]  # registration: per scan
    for held in shared["heldout"]:  # each character, with the sheet fitted on the other two
        assert held["shrink"] > 0.8, held  # measured 0.91-0.92
    assert shared["shrink"] > 0.8
    # per scan, in the order given; one scan a character here, so the same as its row
    assert [r["char"] for r in shared["scans"]] == list(CHARS)
    for row, held in zip(shared["scans"], shared["heldout"], strict=True):
        assert row["shrink"] == pytest.approx(held["shrink"])
    # the values fitted on all three, applied unchanged to each: the gap shrinks as well
    for char, scene, observed in scans:
        assert given_gap(scene, observed, shared["values"])["shrink"] > 0.8, char
    height = shared["effects"][0]["params"]["height_mm"]
    assert height == pytest.approx(LOW_SHEET["height_mm"], abs=0.2)  # measured -1.02


def test_a_shared_fit_needs_two_characters(scans):
    one = [s for s in scans if s[0] == "大"]
    with pytest.raises(TorchcalliError, match="at least two characters"):
        fit_shared(one * 2, ["height_offset"], DiagnoseConfig())
    with pytest.raises(TorchcalliError, match="no effect to share"):
        fit_shared(scans, ["registration"], DiagnoseConfig())


def test_the_script_writes_the_shared_effects(tmp_path):
    """Two characters' run directories, each with its twin scan of the low sheet: the
    scans= form fits the sheet once over both and writes it for the optimiser."""
    from torchcalli.pipeline import load_run

    lines = ["entries:"]
    for char in CHARS[:2]:
        run_dir = unsolved_run(tmp_path / char, char, 256)
        result, cfg = load_run(run_dir)
        scan = write_twin(result, twin(placement=LOW_SHEET), cfg)
        cv2.imwrite(str(run_dir / "scan.png"), scan.observed.numpy())
        lines += [
            f"  - char: {char}",
            f"    run_dir: {run_dir}",
            f"    observed: {run_dir / 'scan.png'}",
        ]
    (tmp_path / "scans.yaml").write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "diag"
    args = [f"scans={tmp_path / 'scans.yaml'}", f"out_dir={out}", "tensorboard=false"]
    done = script(*args, "diagnose.candidates=[height_offset]")
    assert done.returncode == 0, done.stderr
    shared = json.loads((out / "diagnosis.json").read_text())["shared"]
    assert [h["char"] for h in shared["heldout"]] == list(CHARS[:2])
    assert all(h["shrink"] > 0.5 for h in shared["heldout"]), shared["heldout"]
    rows = json.loads((out / "diagnosis.json").read_text())["entries"]
    per_scan = [d["shared_shrink"] for r in rows for d in r["diagnoses"]]
    assert per_scan == pytest.approx([h["shrink"] for h in shared["heldout"]])
    # each scan's own fit names the sheet already: the verdict stays its own
    assert [d["verdict_by"] for r in rows for d in r["diagnoses"]] == ["scan", "scan"]
    for r in rows:  # where the entry's strokes differ, pooled over its scans
        assert set(r["strokes"]) == {"start_late_mm", "end_short_mm", "width_response"}
    assert (out / "shared_effects.yaml").read_text().startswith("effects:\n- name: height_offset")
    assert "shared effects (height_offset)" in done.stdout
    assert "Shared effects" in (out / "report.md").read_text()


def _report(**shrinks: tuple[float, float]) -> dict:
    """A scan's report with each effect's held-out error (before, after)."""
    return {
        "effects": [{"name": n, "gap_before": b, "gap_after": a} for n, (b, a) in shrinks.items()]
    }


def test_the_shared_effects_are_those_that_shrank_the_scans_held_out_strokes_most():
    reports = [
        _report(ink_depletion=(10.0, 8.0), touch_down=(10.0, 9.0), registration=(10.0, 1.0)),
        _report(ink_depletion=(30.0, 27.0), touch_down=(30.0, 29.5), lift=(30.0, 31.0)),
        _report(ink_depletion=(20.0, 18.0), lift=(20.0, 15.0), touch_down=(20.0, 20.0)),
    ]
    # pooled: ink 7/60 = 11.7 %, lift 4/50 = 8 %, touch_down 2.5/60 = 4.2 %; the
    # registration is each scan's own, never shared
    picked = shared_names(reports, DiagnoseConfig(min_gain=0.0, max_effects=3))
    assert picked == ["ink_depletion", "lift", "touch_down"]
    # a further effect needs min_gain of what the best leaves: 0.5 x 88.3 % = 44 %
    assert shared_names(reports, DiagnoseConfig(min_gain=0.5)) == ["ink_depletion"]
    assert shared_names(reports, DiagnoseConfig(min_gain=0.0, max_effects=2)) == picked[:2]
    # 0.06 x 88.3 % = 5.3 %: lift (8 %) is enough, touch_down (4.2 %) is not
    assert shared_names(reports, DiagnoseConfig(min_gain=0.06)) == picked[:2]
    assert shared_names([_report(lift=(5.0, 6.0))], DiagnoseConfig()) == []  # none helps


def test_a_scan_names_the_shared_effects_where_its_own_verdict_names_none():
    rows = [
        {"verdict": {"primary": "registration", "effects": ["registration"]}},
        {"verdict": {"primary": "unexplained", "effects": []}},
        {"verdict": {"primary": "lift", "effects": ["lift"]}, "heldout_shrink": 0.3},
        {"verdict": {"primary": "unexplained", "effects": []}},
        {"verdict": {"primary": "none", "effects": []}},
        {"verdict": {"primary": "none", "effects": []}},
    ]
    fitted = ["ink_depletion", "touch_down"]
    shared = {
        "effects": [{"name": n} for n in fitted],
        "scans": [{"shrink": s} for s in (0.25, 0.2, 0.5, 0.19, 0.5, 0.85)],
    }
    shared_verdicts(rows, shared, DiagnoseConfig())
    assert rows[0]["verdict"] == {
        "primary": "ink_depletion",
        "effects": ["ink_depletion", "touch_down", "registration"],
    }
    assert rows[0]["verdict_by"] == "shared" and rows[0]["heldout_shrink"] == 0.25
    assert rows[1]["verdict"]["effects"] == fitted and rows[1]["verdict_by"] == "shared"
    assert rows[2]["verdict"]["effects"] == ["lift"] and rows[2]["verdict_by"] == "scan"
    assert rows[3]["verdict"]["primary"] == "unexplained"  # 19 %: short of min_shrink
    # a scan within its noise keeps `none` unless they shrink it by none_shrink (0.8)
    assert rows[4]["verdict"]["primary"] == "none" and rows[4]["verdict_by"] == "scan"
    assert rows[5]["verdict"]["effects"] == fitted and rows[5]["verdict_by"] == "shared"
    assert [r["shared_shrink"] for r in rows] == [0.25, 0.2, 0.5, 0.19, 0.5, 0.85]
