"""Property-based tests (hypothesis) of the parsers and public entry points.

Every input either gives a well-formed result or is refused with a
:class:`TorchcalliError` (the one-line user error): never another exception, a NaN
or a partly read value.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchcalli as tc
from torchcalli.brush.calibration import fit_brush, load_measurements
from torchcalli.chars import GLYPH_LIMIT, character_from_json, parse_name, parse_svg_path
from torchcalli.errors import TorchcalliError
from torchcalli.io import load_trajectory

# no example database in the checkout or the user's home; the same examples every run
settings.register_profile(
    "torchcalli",
    database=None,
    derandomize=True,
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
settings.load_profile("torchcalli")


def or_refused(fn, *args):
    """``fn(*args)``, or None where it refuses with a one-line :class:`TorchcalliError`
    (any other exception fails the test)."""
    try:
        return fn(*args)
    except TorchcalliError as exc:
        assert "\n" not in str(exc)
        return None


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=12,
)
coordinates = st.floats(-2 * GLYPH_LIMIT, 2 * GLYPH_LIMIT, allow_nan=False) | st.sampled_from(
    [math.inf, -math.inf, math.nan, 1e30, 1e400]
)


# --------------------------------------------------------------------------- names


@given(st.integers(0, 0x10FFFF).filter(lambda c: not 0xD800 <= c <= 0xDFFF))
def test_name_forms_agree(code):
    """The character itself, U+XXXX and bare hex name the same character, or are all
    refused (a control or unassigned character)."""
    forms = [chr(code), f"U+{code:04X}", f"{code:04x}", f" 0x{code:04x} "]
    got = [or_refused(parse_name, form) for form in forms]
    assert got == [chr(code)] * 4 if chr(code).isprintable() and chr(code).strip() else [None] * 4


@given(st.text(max_size=10) | st.integers() | st.none() | st.floats())
def test_any_name_is_one_character_or_a_user_error(name):
    got = or_refused(parse_name, name)
    assert got is None or (isinstance(got, str) and len(got) == 1 and got.isprintable())


# --------------------------------------------------------------------------- SVG, JSON


in_box = st.floats(-GLYPH_LIMIT, GLYPH_LIMIT)


def mostly(good, bad):
    """``good`` three draws in four, else ``bad``: the valid forms are exercised too."""
    return st.one_of(good, good, good, bad)


@st.composite
def svg_paths(draw, number=coordinates):
    """``M x y`` then L, Q, C and Z commands; ``number`` draws the coordinates."""
    parts = ["Z"]
    for _ in range(draw(st.integers(1, 8))):
        cmd = "M" if parts[-1] == "Z" else draw(st.sampled_from("MLQCZ"))
        n = {"M": 2, "L": 2, "Q": 4, "C": 6, "Z": 0}[cmd]
        parts += [cmd, *(repr(float(v)) for v in draw(st.lists(number, min_size=n, max_size=n)))]
    return " ".join(parts[1:])


any_svg = mostly(svg_paths(in_box), svg_paths() | st.text(alphabet="MLQCZHAmlz0123456789.-e, "))


@given(any_svg)
def test_svg_path_is_finite_polygons_or_a_user_error(path):
    polygons = or_refused(parse_svg_path, path)
    if polygons is not None:
        assert polygons
        for poly in polygons:
            assert poly.ndim == 2 and poly.shape[1] == 2 and len(poly) >= 2
            assert np.isfinite(poly).all() and (np.abs(poly) <= GLYPH_LIMIT).all()


@st.composite
def records(draw):
    """A character record: S outlines and S medians, mostly well formed."""
    n = draw(st.integers(0, 3))
    point = st.lists(mostly(in_box, coordinates), min_size=2, max_size=2)
    median = mostly(st.lists(point, min_size=2, max_size=4), json_values)
    return {
        "strokes": draw(st.lists(mostly(svg_paths(in_box), any_svg), min_size=n, max_size=n)),
        "medians": draw(st.lists(median, min_size=n, max_size=n)),
    }


@given(records() | json_values)
def test_character_record_is_a_character_or_a_user_error(data):
    character = or_refused(character_from_json, "思", data, "test")
    if character is not None:
        assert len(character.strokes) == len(data["strokes"]) >= 1
        for stroke in character.strokes:
            assert np.isfinite(stroke.median).all() and len(stroke.median) >= 2


@given(
    st.lists(
        st.tuples(svg_paths(in_box), st.lists(st.tuples(in_box, in_box), min_size=2, max_size=5)),
        min_size=1,
        max_size=4,
    )
)
def test_a_well_formed_record_is_read_whole(pairs):
    """Outlines inside the glyph box with their medians: every stroke is read, in order,
    with its median as given (an outline without an area is refused)."""
    data = {"strokes": [p for p, _ in pairs], "medians": [[list(q) for q in m] for _, m in pairs]}
    try:
        character = character_from_json("思", data, "test")
    except TorchcalliError as exc:
        assert "has no outline" in str(exc)
        return
    assert [s.median.tolist() for s in character.strokes] == data["medians"]


# --------------------------------------------------------------------------- trajectory files


points = mostly(
    st.lists(st.floats(-200, 200), min_size=3, max_size=3),
    st.lists(st.floats() | st.integers() | st.text(max_size=2), max_size=4),
)


@given(
    st.fixed_dictionaries({"strokes": st.lists(st.lists(points, max_size=4), max_size=3)})
    | json_values
)
def test_trajectory_json_is_strokes_or_a_user_error(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp("traj") / "t.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    loaded = or_refused(load_trajectory, path)
    if loaded is not None:
        strokes, schedule = loaded
        assert strokes and all(s.ndim == 2 and s.shape[1] == 3 for s in strokes)
        assert schedule is None


@given(st.lists(st.lists(st.tuples(*[st.floats(-200, 200)] * 3), min_size=1), min_size=1))
def test_a_well_formed_trajectory_json_is_read_whole(tmp_path_factory, strokes):
    path = tmp_path_factory.mktemp("traj") / "t.json"
    path.write_text(json.dumps({"strokes": strokes}), encoding="utf-8")
    got, _ = load_trajectory(path)
    assert [g.tolist() for g in got] == [
        [list(map(float, torch.tensor(p, dtype=torch.float32).tolist())) for p in s]
        for s in strokes
    ]


tensors = st.builds(
    lambda shape: torch.zeros(shape), st.lists(st.integers(0, 4), min_size=0, max_size=3)
)
pt_contents = st.recursive(
    tensors | st.integers() | st.text(max_size=4) | st.none(),
    lambda inner: (
        st.lists(inner, max_size=3)
        | st.dictionaries(st.sampled_from(["trajectory", "metrics", "x"]), inner)
    ),
    max_leaves=6,
)


@given(pt_contents)
def test_trajectory_pt_is_tensors_or_a_user_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("traj") / "t.pt"
    torch.save(data, path)
    loaded = or_refused(load_trajectory, path)
    if loaded is not None:
        strokes = loaded[0]
        assert isinstance(strokes, torch.Tensor) or all(
            isinstance(s, torch.Tensor) for s in strokes
        )


@given(pt_contents)
def test_simulate_takes_what_the_loader_gives_or_refuses_it(tmp_path_factory, data):
    """What ``scripts/simulate.py`` reads goes to ``simulate``: ink or a user error."""
    path = tmp_path_factory.mktemp("traj") / "t.pt"
    torch.save(data, path)
    ink = or_refused(lambda: tc.simulate(load_trajectory(path)[0]))
    if ink is not None:
        assert torch.isfinite(ink).all() and ink.min() >= 0 and ink.max() <= 1


# --------------------------------------------------------------------------- calibration tables


row = st.tuples(
    mostly(st.floats(0, 0.012), st.floats(-0.1, 0.1)),  # z m
    *(mostly(st.floats(0, 20), st.floats(-20, 20)) for _ in range(2)),  # width, drag mm
    st.floats(-5, 5),  # offset mm
)
cells = st.floats().map(repr) | st.sampled_from(["x", "", "1e", "--1", "#"])
table_lines = st.lists(
    mostly(row.map(lambda r: " ".join(map(repr, r))), st.lists(cells, max_size=5).map(" ".join)),
    max_size=8,
)


@given(table_lines)
def test_measurement_table_is_rows_or_a_user_error(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("cal") / "table.txt"
    path.write_text("\n".join(lines), encoding="utf-8")
    table = or_refused(load_measurements, path)
    if table is None:
        return
    assert table.ndim == 2 and table.shape[1] == 4 and np.isfinite(table).all()
    cal = or_refused(fit_brush, table)
    if cal is not None:
        assert cal.width[0] > 0 and all(math.isfinite(c) for c in (*cal.width, *cal.drag))


@given(
    st.lists(st.floats(0.0005, 0.012), min_size=3, max_size=10, unique=True),
    st.floats(0.5, 2.0),
    st.floats(0.2, 1.0),
)
def test_a_brush_fitted_to_a_wider_deeper_table_paints_wider_deeper(depths, slope, drag):
    """A table whose width grows with depth gives a Width that grows with depth."""
    z = np.asarray(depths)
    rows = np.stack([z, slope * z * 1000, drag * z * 1000 + 0.5, 0.1 * z * 1000], axis=1)
    cal = fit_brush(rows)
    assert cal.width[0] == pytest.approx(slope, rel=1e-6)


# --------------------------------------------------------------------------- simulate


def _stroke(start, angle, length, z, samples=24):
    t = torch.linspace(0, 1, samples, dtype=torch.float64)
    x = start[0] + length * math.cos(angle) * t
    y = start[1] + length * math.sin(angle) * t
    return torch.stack((x, y, torch.as_tensor(z, dtype=torch.float64).expand(samples)), 1)


finite_paths = st.lists(
    st.tuples(st.floats(-50, 170), st.floats(-50, 170), st.floats(-20, 40)),
    min_size=1,
    max_size=12,
)


@pytest.mark.parametrize("kind", ["dynamic", "simple"])
@given(st.lists(finite_paths, min_size=1, max_size=3))
def test_simulate_over_finite_inputs_is_ink_in_0_1(kind, strokes):
    """Any finite trajectory (off the page, above it, pressed too deep): no NaN, ink in
    [0, 1] and a finite gradient."""
    traj = [torch.tensor(s, dtype=torch.float64, requires_grad=True) for s in strokes]
    ink = or_refused(tc.simulate, traj, {"kind": kind})
    if ink is None:  # a stroke of one sample
        assert any(len(s) < 2 for s in strokes)
        return
    assert torch.isfinite(ink).all() and ink.min() >= 0 and ink.max() <= 1
    ink.sum().backward()
    assert all(torch.isfinite(t.grad).all() for t in traj)


@pytest.mark.parametrize("kind", ["dynamic", "simple"])
@given(
    st.tuples(st.floats(20, 100), st.floats(20, 100)),
    st.floats(0, 2 * math.pi),
    st.floats(5, 40),
    st.floats(0.5, 8.0),
    st.floats(0.25, 4.0),
)
def test_simulate_inks_more_when_pressed_deeper(kind, start, angle, length, z, dz):
    """Over the calibrated range (0.5-12 mm), a deeper press never paints less ink."""
    shallow = tc.simulate([_stroke(start, angle, length, z)], brush={"kind": kind})
    deep = tc.simulate([_stroke(start, angle, length, z + dz)], brush={"kind": kind})
    assert float(deep.sum()) >= float(shallow.sum())
