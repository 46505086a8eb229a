"""Effects shared across characters: fitted on some characters, they improve another."""

from __future__ import annotations

import pytest
import torch

from tests.conftest import twin
from tests.test_sim2real_diagnose import app
from torchcalli.chars import load_character
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import initial_result, setup
from torchcalli.sim2real.diagnose import DiagnoseConfig
from torchcalli.sim2real.run import diagnose, given_gap, observed_ink
from torchcalli.sim2real.shared import fit_shared
from torchcalli.twin import write_twin

CHARS = ("大", "口", "山")
#: One sheet for every character: 1 mm lower than calibrated (the twin's, not the catalog's).
LOW_SHEET = {"height_mm": -1.0}


@pytest.fixture(scope="module")
def scans():
    cfg = app()
    world = twin(calibration=LOW_SHEET)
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
