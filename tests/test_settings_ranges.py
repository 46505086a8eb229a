"""Every setting of every job has a range, checked before any work (issue 31, settings).

Each numbered case of the issue is a test here; then a property test over every
numeric field of every job's schema: any value, NaN, inf, huge or negative, gives
a clean pass of ``check()`` or a one-line :class:`TorchcalliError`, never another
exception.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from tests.conftest import REPO
from torchcalli.brush import DynamicBrushConfig, SimpleBrushConfig
from torchcalli.brush.calibration import fit_brush
from torchcalli.config import AppConfig, CanvasConfig
from torchcalli.effects import load_effects
from torchcalli.errors import TorchcalliError
from torchcalli.jobs import DatasetJobConfig, RobotJobConfig, SimulateConfig
from torchcalli.optimize import setup
from torchcalli.sim2real.fit import DiagnoseConfig
from torchcalli.sim2real.validate import ValidateConfig
from torchcalli.twin import TwinConfig
from torchcalli.twin.arm import ArmConfig, validate
from torchcalli.twin.placement import PlacementConfig

NAN, INF = math.nan, math.inf


def refused(fn, *args, match: str) -> str:
    """The one-line TorchcalliError ``fn(*args)`` raises, matching ``match``."""
    with pytest.raises(TorchcalliError, match=match) as info:
        fn(*args)
    assert "\n" not in str(info.value)
    return str(info.value)


def app(**parts) -> AppConfig:
    """A small main job with some parts replaced: ``app(optimize={"beta": nan})``."""
    cfg = AppConfig(char="二", tensorboard=False, canvas=CanvasConfig(pixels=64, eval_pixels=64))
    for part, values in parts.items():
        if isinstance(values, dict):
            for key, value in values.items():
                setattr(getattr(cfg, part), key, value)
        else:
            setattr(cfg, part, values)
    return cfg


# -- case 7: a numeric string in effects.yaml ----------------------------------------------


@pytest.mark.parametrize("value", ['"0.3"', "1e308"])  # YAML 1.1 reads 1e308 as a string
def test_7_effects_file_with_a_string_value_is_one_line(tmp_path, value):
    path = tmp_path / "effects.yaml"
    path.write_text(f"effects:\n- name: paper_bleed\n  params:\n    sigma_mm: {value}\n")
    message = refused(load_effects, path, match=r"paper_bleed\.sigma_mm must be a number")
    assert str(path) in message


def test_7_optimize_refuses_the_effects_file_before_a_run_directory(tmp_path):
    path = tmp_path / "effects.yaml"
    path.write_text('effects:\n- name: paper_bleed\n  params:\n    sigma_mm: "0.3"\n')
    done = run_script(
        tmp_path, "optimize.py", "char=二", f"sim2real.effects={path}", "solver.max_iters=1"
    )
    assert_one_line_exit_2(done, "paper_bleed.sigma_mm must be a number")
    assert not (tmp_path / "run").exists()


# -- case 9: unchecked values that crashed ---------------------------------------------------


def test_9_arm_step_hz_is_bounded():
    refused(
        validate, ArmConfig(step_hz=1e12), match=r"twin\.arm\.step_hz = 1000000000000\.0 is out of"
    )
    cfg = TwinConfig()
    cfg.arm.step_hz = 1e12
    refused(cfg.check, match=r"twin\.arm\.step_hz")
    validate(ArmConfig(step_hz=4000.0))  # what test_twin_arm runs at


def test_9_diagnose_region_is_bounded():
    refused(DiagnoseConfig(region_mm=INF).check, match=r"diagnose\.region_mm = inf: use")
    refused(DiagnoseConfig(region_mm=1e6).check, match=r"diagnose\.region_mm = 1000000\.0 is")


def test_9_brush_width_of_1e300_is_refused_before_the_solve():
    brush = DynamicBrushConfig(width=[1e300, 0.0])
    refused(setup, app(brush=brush), match=r"brush\.width = \[1e\+300, 0\.0\] is out of range")


def test_9_a_loaded_run_is_checked_and_names_its_file(tmp_path):
    from torchcalli.pipeline import load_run, run

    cfg = app(optimize={"enabled": False})
    run(cfg, tmp_path)
    saved = tmp_path / ".hydra" / "config.yaml"
    saved.parent.mkdir()
    doc = OmegaConf.structured(cfg)
    doc.canvas.eval_pixels = -4
    OmegaConf.save(doc, saved)
    message = refused(load_run, tmp_path, match=r"canvas\.eval_pixels = -4 is out of range")
    assert message.startswith(f"{saved}: ")


# -- case 10: NaN and inf accepted silently -------------------------------------------------


@pytest.mark.parametrize("key, value", [("beta", NAN), ("tether", INF), ("beta_end", NAN)])
def test_10_nan_and_inf_weights_are_refused(key, value):
    refused(setup, app(optimize={key: value}), match=rf"optimize\.{key} = {value}: use a finite")


def test_10_diagnose_prior_nan_is_refused():
    refused(DiagnoseConfig(prior=NAN).check, match=r"diagnose\.prior = nan: use a finite")


# -- case 14: the twin's placement within physical ranges ------------------------------------


@pytest.mark.parametrize(
    "key, value",
    [("height_mm", 1e9), ("height_mm", 1e4), ("height_mm", -1e9), ("shift_mm", [1e9, 0.0])],
)
def test_14_placement_error_is_a_few_tens_of_mm_at_most(key, value):
    cfg = PlacementConfig(enabled=True, **{key: value})
    refused(cfg.check, match=rf"twin\.placement\.{key} = .* is out of range: use .*\[-\d+, \d+\]")


def test_14_the_presets_values_pass():
    PlacementConfig(enabled=True, height_mm=-0.6, shift_mm=[0.8, -0.5]).check()
    PlacementConfig(enabled=True, height_mm=-20.0, shift_mm=[30.0, -30.0]).check()


# -- case 15: physical brushes and canvases --------------------------------------------------


def test_15_calibrate_refuses_widths_of_1e300():
    table = [[0.001, 1e300, 1.5, 0], [0.002, 2.2, 2, 1], [0.003, 3, 3, 1.3]]
    refused(fit_brush, np.array(table), match=r"row 1: width 1e\+300 mm is beyond 100 mm")


def test_15_calibrate_refuses_a_fitted_brush_its_check_refuses():
    table = [[0.001, 1.8, 1.5, 0], [0.002, 2.2, 2, 1], [0.003, 3, 3, 90]]
    refused(fit_brush, np.array(table), match=r"the fitted brush is refused: brush\.offset")


@pytest.mark.parametrize(
    "brush, match",
    [
        (DynamicBrushConfig(width=[-1.0, 0.0]), r"brush\.width = \[-1\.0, 0\.0\] gives -1 mm"),
        (SimpleBrushConfig(radius_slope=0.0), r"brush radius .* gives 0 mm"),
    ],
)
def test_15_a_brush_that_paints_nothing_over_the_press_range_is_refused(brush, match):
    refused(setup, app(brush=brush), match=match)


@pytest.mark.parametrize("size_mm", [1e-9, 1e9, 0.5, 1001.0])
def test_15_canvas_size_is_physical(size_mm):
    refused(setup, app(canvas={"size_mm": size_mm}), match=r"canvas\.size_mm = .* \[1, 1000\] mm")


# -- every numeric field of every job ---------------------------------------------------------


def _defaults(job: str):
    """A job's schema with its defaults, and what checks it."""
    if job == "optimize":
        cfg = AppConfig()
    elif job == "optimize brush=simple":
        cfg = AppConfig(brush=SimpleBrushConfig())
    elif job == "dataset":
        cfg = DatasetJobConfig(out="unused")
    elif job == "simulate":
        cfg = SimulateConfig(trajectory="unused", out="unused.png", brush=DynamicBrushConfig())
    elif job == "robot":
        cfg = RobotJobConfig()
    elif job == "write_twin":
        return TwinConfig(), lambda c: c.check(120.0)
    elif job == "diagnose":
        cfg = DiagnoseConfig()
    else:
        cfg = ValidateConfig()
    return cfg, lambda c: c.check()


JOBS = (
    "optimize",
    "optimize brush=simple",
    "dataset",
    "simulate",
    "robot",
    "write_twin",
    "diagnose",
    "validate_sim2real",
)


def numeric_fields(cfg, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted path, "int", "float", "list[int]" or "list[float]") of every numeric field."""
    out = []
    for f in dataclasses.fields(cfg):
        value, path = getattr(cfg, f.name), f"{prefix}{f.name}"
        kind = str(f.type).replace(" | None", "")
        if dataclasses.is_dataclass(value):
            out += numeric_fields(value, f"{path}.")
        elif kind in ("int", "float", "list[int]", "list[float]"):
            out.append((path, kind))
    return out


def test_every_job_has_numeric_fields_to_walk():
    counts = {job: len(numeric_fields(_defaults(job)[0])) for job in JOBS}
    assert all(n >= 3 for n in counts.values()), counts
    for job in JOBS:  # the defaults pass
        cfg, check = _defaults(job)
        check(cfg)


EDGES = [NAN, INF, -INF, 1e308, -1e308, 1e300, 1e12, 1e9, -1e9, 0.0, -0.0, -1.0, 1e-300, 0.5]
NUMBER = st.one_of(
    st.sampled_from(EDGES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
    st.integers(-3, 3),
)


def _value(kind: str):
    return st.lists(NUMBER, max_size=4) if kind.startswith("list") else NUMBER


@pytest.mark.parametrize("job", JOBS)
@settings(derandomize=True, max_examples=300, deadline=None)
@given(data=st.data())
def test_any_value_of_any_setting_passes_or_is_one_line(job, data):
    cfg, check = _defaults(job)
    fields = numeric_fields(cfg)
    for _ in range(data.draw(st.integers(1, 3))):
        path, kind = data.draw(st.sampled_from(fields))
        *parents, name = path.split(".")
        owner = cfg
        for p in parents:
            owner = getattr(owner, p)
        setattr(owner, name, data.draw(_value(kind)))
    try:
        check(cfg)
    except TorchcalliError as exc:
        assert "\n" not in str(exc) and str(exc).strip(), repr(exc)


# -- the scripts: one line, exit 2, nothing written -------------------------------------------


def run_script(tmp_path, script: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(REPO / "scripts" / script), *args]
    if script == "optimize.py":
        cmd.append(f"hydra.run.dir={tmp_path}/run")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)


def assert_one_line_exit_2(done: subprocess.CompletedProcess, needle: str) -> None:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith("error: ") and needle in lines[0], done.stderr


def test_optimize_refuses_nan_before_a_run_directory(tmp_path):
    done = run_script(tmp_path, "optimize.py", "char=二", "optimize.beta=nan")
    assert_one_line_exit_2(done, "optimize.beta = nan: use a finite number in [0, 1000]")
    assert not (tmp_path / "run").exists()
