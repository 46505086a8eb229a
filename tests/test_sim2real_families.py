"""The effect families of the validation: written apart, and named by the diagnosis."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.conftest import REPO
from tests.test_sim2real_diagnose import app as diagnosis_app
from torchcalli.canvas import Canvas
from torchcalli.chars import load_character
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import optimize_loaded, setup
from torchcalli.sim2real import families
from torchcalli.sim2real.diagnose import diagnose, observed_ink
from torchcalli.sim2real.fit import NONE, DiagnoseConfig
from torchcalli.sim2real.validate import CONFIDENT, ValidateConfig, summarise
from torchcalli.simulate import as_brush

CHAR = "大"  # three strokes, among the characters the validation never draws


class Strong:
    """An rng that draws every strength at the top of its range, with a + sign."""

    def uniform(self, low, high, size=None):
        return high if size is None else np.full(size, float(high))

    def choice(self, options):
        return options[-1]

    def integers(self, low, high=None):
        return 0 if high is None else low


@pytest.fixture(scope="module")
def run():
    app = diagnosis_app()
    result = optimize_loaded([load_character(CHAR)], setup(app))[0]
    world = families.World(
        result.trajectory.detach().double(),
        result.schedule,
        as_brush(app.brush),
        Canvas(size_mm=app.canvas.size_mm, pixels=app.canvas.eval_pixels),
        app.splat,
        app.robot.descent.touch_speed,
    )
    return result, app, world


_DIAGNOSED: dict = {}


def diagnosed(run, name: str):
    """The diagnosis of the form at its strongest setting (once per form)."""
    if name not in _DIAGNOSED:
        result, app, world = run
        strength = families.FORMS[name].strength(Strong())
        scan = families.write(name, world, strength, seed=3)
        _DIAGNOSED[name] = diagnose(result, app, observed_ink(scan), DiagnoseConfig())
    return _DIAGNOSED[name]


def confidently_named(d) -> str | None:
    """The catalog effect a diagnosis names with confidence, if any."""
    chosen = d.report["chosen"]
    if chosen is None or chosen["heldout_shrink"] < CONFIDENT:
        return None
    return d.report["verdict"]["primary"]


def test_families_import_neither_the_twin_nor_the_catalog():
    code = (
        "import sys, torchcalli.sim2real.families\n"
        "bad = [m for m in sys.modules if m.startswith(('torchcalli.twin', "
        "'torchcalli.effects'))]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_every_family_has_forms_and_every_form_a_family():
    assert set(families.FAMILIES) == {f.family for f in families.FORMS.values()}
    for family in families.FAMILIES:
        if family != "none":
            assert sum(f.family == family for f in families.FORMS.values()) >= 3, family


def test_a_form_changes_the_page_and_none_does_not(run):
    _, _, world = run
    plain = families.write("none", world, {}, seed=0).astype(float)
    for name in ("lag first iso height rest", "ink length lightening linear", "brush slower"):
        scan = families.write(name, world, families.FORMS[name].strength(Strong()), seed=0)
        assert np.abs(scan.astype(float) - plain).mean() > 1.0, name
    again = families.write("none", world, {}, seed=0)
    assert np.array_equal(again, plain.astype(np.uint8)), "a seed writes the same scan"


def test_an_unknown_form_is_a_user_error(run):
    with pytest.raises(TorchcalliError, match="unknown effect form 'wobbly'"):
        families.write("wobbly", run[2], {})
    with pytest.raises(TorchcalliError, match="validate.source"):
        ValidateConfig(source="real").check()
    with pytest.raises(TorchcalliError, match="unknown effect form"):
        ValidateConfig(forms=["lag sideways"]).check()


#: Strong forms the diagnosis gets wrong on 大 (known failures, reported).
WIDENED = (
    "a sheet 1.2 mm high widens the strokes until the registration scales the scan by over "
    "2 % and applies it; registered, the scan is best fitted by a thinning paper_bleed (61 %) "
    "over height_offset (50 %)"
)
#: width_scale's offset (a w + b) widens every mark as a bleed does: measured on 大
BLURRED = (
    "a blur of sigma 0.9 mm read at ink 0.35 widens every stroke by about 0.4 mm: "
    "width_scale's offset fits it as well as paper_bleed (87 % against 94 % held out) and "
    "wins the close call on the finer raster (95 % against 93 %)"
)
MISSED = {
    "sheet offset": WIDENED,
    "bleed blur": BLURRED,
    "lag second iso height rest": (
        "two lags of 0.4 s in series with the height, from rest, leave 大 at IoU 0.986 with "
        "the simulation, above none's 0.985, and no effect shrinks the gap by 80 % "
        "(path_lag's fits end at 0.055 s, -9 % held out): verdict none"
    ),
}
MISNAMED = {"sheet offset": WIDENED, "bleed blur": BLURRED}


def _cases(outside: bool, known: dict) -> list:
    """The forms of catalog families (or outside the catalog): each family's first in
    the default run, the others with ``-m slow`` (a diagnosis each); the known failures
    as strict xfails."""
    seen, out = set(), []
    for name, form in families.FORMS.items():
        if (families.FAMILIES[form.family] is None) != outside:
            continue
        marks = [] if form.family not in seen else [pytest.mark.slow]
        seen.add(form.family)
        if name in known:
            marks.append(pytest.mark.xfail(strict=True, reason=known[name]))
        out.append(pytest.param(name, marks=marks))
    return out


COVERED = _cases(False, MISSED)
NAMED = _cases(False, MISNAMED) + _cases(True, {})


@pytest.mark.parametrize("name", COVERED)
def test_a_strong_form_is_identified(run, name):
    d = diagnosed(run, name)
    expected = families.FAMILIES[families.FORMS[name].family]
    assert d.report["verdict"]["primary"] in expected, (name, d.report["effects"])


@pytest.mark.parametrize("name", NAMED)
def test_a_form_is_never_confidently_named_as_another_effect(run, name):
    expected = families.FAMILIES[families.FORMS[name].family] or ()
    named = confidently_named(diagnosed(run, name))
    assert named is None or named in expected, (name, named)


def test_summarise_counts_a_family_verdict_among_its_effects():
    rows = [
        {
            "effect": "lag delay",
            "expected": ["tracking_lag", "path_lag"],
            "primary": "path_lag",
            "shrink": 0.8,
            "time_s": 1.0,
        },
        {
            "effect": "lag delay",
            "expected": ["tracking_lag", "path_lag"],
            "primary": "paper_bleed",
            "shrink": 0.3,
            "time_s": 1.0,
        },
        {"effect": "none", "expected": [NONE], "primary": NONE, "shrink": None, "time_s": 1.0},
        {
            "effect": "outside wobble",
            "expected": None,
            "primary": "path_lag",
            "shrink": 0.6,
            "time_s": 1.0,
        },
    ]
    s = summarise(rows)
    assert s["accuracy_covered"] == 0.5 and s["covered"] == 2
    assert s["none_correct"] == 1.0
    assert s["confident_misattribution_outside"] == 1.0
    assert s["confusion"]["lag delay"] == {NONE: 0, "paper_bleed": 1, "path_lag": 1}
    assert torch.tensor(s["median_shrink_correct"]) == pytest.approx(0.8)
