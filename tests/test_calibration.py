"""Brush calibration: the authors' measurements, the fit, scripts/calibrate.py."""

from __future__ import annotations

import dataclasses
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests.conftest import REPO
from torchcalli.brush import DynamicBrush, DynamicBrushConfig, build_brush
from torchcalli.brush.calibration import fit_brush, load_measurements, metres_to_mm
from torchcalli.errors import TorchcalliError

PYTHON = REPO / ".venv" / "bin" / "python"
SCRIPT = REPO / "scripts" / "calibrate.py"

# known polynomials in metres (highest power first) for a synthetic table
WIDTH_M, DRAG_M, OFFSET_M = (1.5, -2e-4), (0.5, 1e-3), (-20.0, 0.6, -1e-4)


def _synthetic_table(path: Path) -> np.ndarray:
    z = np.linspace(0.001, 0.015, 12)
    cols = [np.polyval(c, z) * 1000.0 for c in (WIDTH_M, DRAG_M, OFFSET_M)]
    table = np.column_stack([z, *cols])
    lines = ["# z: width, drag, offset", *("\t".join(f"{v:.12g}" for v in row) for row in table)]
    path.write_text("\n".join(lines) + "\n#0.02\t99\t99\t99\n", encoding="utf-8")
    return table


def _lstsq(z, y, deg):
    """Least squares by an explicit Vandermonde solve (independent of numpy.polyfit)."""
    a = np.vander(z, deg + 1)
    coeffs, *_ = np.linalg.lstsq(a, y, rcond=None)
    return coeffs, float(np.sqrt(np.mean((a @ coeffs - y) ** 2)))


def test_fit_reproduces_published_coefficients(realdata):
    table = load_measurements(realdata / "brush_measurements.tsv")
    assert table.shape == (30, 4)  # 33 rows, the 3 '#' rows removed (two outliers and one more)
    cal = fit_brush(table)
    # the README's fit, in metres, to the digits it gives
    assert round(cal.width_m[0], 4) == 1.1903 and f"{cal.width_m[1]:.1e}" == "-3.2e-04"
    assert round(cal.drag_m[0], 4) == 0.6645 and f"{cal.drag_m[1]:.2e}" == "1.03e-03"
    assert round(cal.offset_m[0], 2) == -33.56
    assert round(cal.offset_m[1], 4) == 0.7308 and f"{cal.offset_m[2]:.1e}" == "-2.1e-04"
    # mm coefficients and residuals agree with an independent least-squares solve
    for col, name, deg in ((1, "width", 1), (2, "drag", 1), (3, "offset", 2)):
        coeffs, rms = _lstsq(table[:, 0] * 1000.0, table[:, col], deg)
        assert np.allclose(getattr(cal, name), coeffs, rtol=1e-9, atol=1e-12)
        assert getattr(cal, f"rms_{name}") == pytest.approx(rms, rel=1e-9)
    # the config defaults are this fit, to the 6 to 9 digits the authors' code kept
    default = DynamicBrushConfig()
    for name in ("width", "drag", "offset"):
        assert np.allclose(getattr(cal.to_config(), name), getattr(default, name), rtol=2e-6)


def test_commented_rows_are_the_removed_ones(realdata):
    text = (realdata / "brush_measurements.tsv").read_text(encoding="utf-8").splitlines()
    rows = [ln.lstrip("#").split() for ln in text if ln.strip() and not ln.startswith("# ")]
    every = np.array([[float(v) for v in r] for r in rows])
    assert every.shape == (33, 4)
    cal = fit_brush(every)  # with the outliers the published fit is not reproduced
    assert round(cal.width_m[0], 4) != 1.1903 and round(cal.offset_m[0], 2) != -33.56


def test_metres_to_mm_golden():
    assert metres_to_mm((2.0, 3.0, 4.0)) == pytest.approx((0.002, 3.0, 4000.0))
    assert metres_to_mm((1.1903, -3.2e-4)) == pytest.approx((1.1903, -0.32))


def test_fit_recovers_known_polynomials(tmp_path):
    table = _synthetic_table(tmp_path / "m.tsv")
    loaded = load_measurements(tmp_path / "m.tsv")
    assert np.allclose(loaded, table, rtol=1e-11)
    cal = fit_brush(loaded)
    assert cal.rows == 12
    assert np.allclose(cal.width_m, WIDTH_M, rtol=1e-8)
    assert np.allclose(cal.drag_m, DRAG_M, rtol=1e-8)
    assert np.allclose(cal.offset_m, OFFSET_M, rtol=1e-7)
    assert np.allclose(cal.offset, (-0.02, 0.6, -0.1), rtol=1e-7)
    assert max(cal.rms_width, cal.rms_drag, cal.rms_offset) < 1e-9
    base = DynamicBrushConfig(root_ratio=0.333, inertia_width=0.0)
    cfg = cal.to_config(base)
    assert cfg.root_ratio == 0.333 and cfg.inertia_width == 0.0
    assert cfg.offset == list(cal.offset)
    assert isinstance(DynamicBrush(cfg), DynamicBrush)


def test_load_measurements_errors(tmp_path):
    with pytest.raises(TorchcalliError, match="measurement file not found"):
        load_measurements(tmp_path / "missing.tsv")
    empty = tmp_path / "empty.tsv"
    empty.write_text("# z: width, drag, offset\n\n", encoding="utf-8")
    with pytest.raises(TorchcalliError, match="no measurements in"):
        load_measurements(empty)
    for row in ("0.002 1.5 2.0", "0.002 1.5 x 2.0", "0.002 1.5 nan 2.0", "0.1 2 3 4 5"):
        bad = tmp_path / "bad.tsv"
        bad.write_text(f"# header\n0.001 1 2 3\n{row}\n", encoding="utf-8")
        with pytest.raises(TorchcalliError, match=r"bad\.tsv:3: expected 4 numbers"):
            load_measurements(bad)


def test_fit_brush_errors():
    with pytest.raises(TorchcalliError, match=r"shape \(R, 4\)"):
        fit_brush(np.zeros((5, 3)))
    with pytest.raises(TorchcalliError, match="3 or more depths"):
        fit_brush(np.array([[0.001, 1, 1, 1], [0.002, 2, 2, 2], [0.002, 2, 2, 2.0]]))
    with pytest.raises(TorchcalliError, match="NaN"):
        fit_brush(np.array([[0.001, 1, 1, 1], [0.002, np.nan, 2, 2], [0.003, 2, 2, 2.0]]))


@pytest.mark.parametrize(
    "table, message",
    [
        # depths in mm instead of m: a brush that would paint nothing
        ([[1.0, 1.8, 1.5, 0], [2.0, 2.2, 2.0, 1], [3.0, 3.0, 3.0, 1.3]], "z is in metres"),
        ([[0.001, 1.8, 1.5, 0], [0.002, -2.2, 2, 1], [0.003, 3, 3, 1.3]], "row 2: width -2.2"),
        ([[0.001, 1.8, -1.5, 0], [0.002, 2.2, 2, 1], [0.003, 3, 3, 1.3]], "row 1: drag -1.5"),
        ([[0.001, 3.0, 1.5, 0], [0.002, 2.2, 2, 1], [0.003, 1.8, 3, 1.3]], "Width falls"),
    ],
)
def test_fit_brush_refuses_impossible_tables(table, message):
    with pytest.raises(TorchcalliError, match=message):
        fit_brush(np.array(table))


# -- scripts/calibrate.py -------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every script case at once (each start imports torch): name -> (result, workdir)."""
    root = tmp_path_factory.mktemp("calibrate")
    cases = {}
    for name in ("ok", "missing", "empty", "malformed", "no_arg"):
        (root / name).mkdir()
    _synthetic_table(root / "ok" / "table.tsv")
    (root / "empty" / "table.tsv").write_text("# only a comment\n", encoding="utf-8")
    (root / "malformed" / "table.tsv").write_text("0.001 1 2 3\n0.002 1 2\n", encoding="utf-8")
    args = {
        "ok": ["measurements=table.tsv", "out=conf/brush/calibrated.yaml"],
        "missing": ["measurements=nope.tsv", "out=out.yaml"],
        "empty": ["measurements=table.tsv", "out=out.yaml"],
        "malformed": ["measurements=table.tsv", "out=out.yaml"],
        "no_arg": ["out=out.yaml"],
    }
    procs = {
        name: subprocess.Popen(
            [str(PYTHON), str(SCRIPT), *a],
            cwd=root / name,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, a in args.items()
    }
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        cases[name] = (proc.returncode, out, err, root / name)
    return cases


def test_calibrate_script_writes_a_brush_config_group_option(runs):
    rc, out, err, workdir = runs["ok"]
    assert rc == 0, err
    written = workdir / "conf" / "brush" / "calibrated.yaml"  # relative to the user's cwd
    assert written.is_file()
    assert "width" in out and "rms" in out and str(written) in out
    # every key of the schema, as conf/brush/dynamic.yaml selects it
    keys = {"defaults"} | {f.name for f in dataclasses.fields(DynamicBrushConfig)}
    assert set(OmegaConf.load(written).keys()) == keys
    assert (
        OmegaConf.load(written).defaults
        == OmegaConf.load(REPO / "conf/brush/dynamic.yaml").defaults
    )
    with initialize_config_dir(config_dir=str(workdir / "conf"), version_base=None):
        cfg = compose(overrides=["+brush=calibrated"])
    brush = build_brush(cfg.brush)
    assert isinstance(brush, DynamicBrush)
    expected = fit_brush(load_measurements(workdir / "table.tsv"))
    assert np.allclose(brush.offset_coeffs, expected.offset, rtol=1e-12)
    assert np.allclose(brush.width_coeffs, expected.width, rtol=1e-12)
    assert [p.name for p in written.parent.iterdir()] == ["calibrated.yaml"]  # no temp files


@pytest.mark.parametrize(
    "name, message",
    [
        ("missing", "measurement file not found"),
        ("empty", "no measurements in"),
        ("malformed", r"table\.tsv:2: expected 4 numbers"),
        ("no_arg", "measurements=FILE"),
    ],
)
def test_calibrate_script_bad_input(runs, name, message):
    rc, out, err, workdir = runs[name]
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert re.search(message, lines[0])
    assert "Traceback" not in err + out
    assert not (workdir / "out.yaml").exists()
    assert {p.name for p in workdir.iterdir()} <= {"table.tsv"}  # nothing written
