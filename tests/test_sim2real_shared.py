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
from torchcalli.sim2real.shared import fit_shared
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
    assert (out / "shared_effects.yaml").read_text().startswith("effects:\n- name: height_offset")
    assert "shared effects (height_offset)" in done.stdout
    assert "Shared effects" in (out / "report.md").read_text()
