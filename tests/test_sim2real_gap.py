"""torchcalli.sim2real scan, registration, gap and charts: reading scans, registering them,
the gap and its pictures."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

import torchcalli as tc
from tests.conftest import synthetic_strokes
from torchcalli.brush import SimpleBrush
from torchcalli.brush.config import SimpleBrushConfig
from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import composite
from torchcalli.sim2real import registration
from torchcalli.sim2real.charts import (
    stroke_error_chart,
    stroke_error_figure,
    width_chart,
    width_figure,
)
from torchcalli.sim2real.gap import gap, overlay_map, width_response
from torchcalli.sim2real.registration import register, similarity_matrix
from torchcalli.sim2real.scan import load_scan, resample, sample

P = 256
SIZE = 120.0
MM = SIZE / P


def capsule(path: np.ndarray, radius: float) -> np.ndarray:
    """(P, P) ink of a disc of ``radius`` mm swept along ``path`` (K, 2) mm.

    The ink ramps linearly from 1 to 0 over 2 px across the outline, so its
    0.5 contour (and its bilinear interpolation's) lies exactly on the outline.
    """
    c = (np.arange(P) + 0.5) * MM
    x, y = np.meshgrid(c, c)
    d = np.full((P, P), np.inf)
    for a, b in zip(path[:-1], path[1:], strict=True):
        ab = b - a
        t = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / max(ab @ ab, 1e-12), 0, 1)
        d = np.minimum(d, np.hypot(x - a[0] - t * ab[0], y - a[1] - t * ab[1]))
    return np.clip(0.5 + (radius - d) / (2 * MM), 0.0, 1.0)


def stack(strokes: np.ndarray) -> np.ndarray:
    return 1.0 - np.prod(1.0 - strokes, axis=0)


@pytest.fixture(scope="module")
def trajectories() -> list[np.ndarray]:
    """A line (80 mm), an arc (30 pi mm) and a hook: (M_s, 3) mm each."""
    return [s.numpy() for s in synthetic_strokes()]


@pytest.fixture(scope="module")
def capsules(trajectories) -> np.ndarray:
    """(3, P, P) the three strokes as capsules of radius 2 mm (4 mm wide)."""
    return np.stack([capsule(t[:, :2], 2.0) for t in trajectories])


@pytest.fixture(scope="module")
def simulated() -> np.ndarray:
    """(P, P) the synthetic strokes through the dynamic brush."""
    ink = tc.simulate(synthetic_strokes(), canvas=Canvas(SIZE, P))
    return composite(ink).numpy().astype(np.float64)


def _masks(char: str) -> np.ndarray:
    return tc.load_character(char).mask(Canvas(SIZE, P)).numpy().astype(np.float64)


# --------------------------------------------------------------------------- scans


def test_load_scan_reads_png_and_jpeg_by_content(tmp_path, capsules):
    ink = stack(capsules)
    gray = np.round((1 - ink) * 255).astype(np.uint8)
    color = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    png = tmp_path / "scan.png"
    png.write_bytes(cv2.imencode(".png", color)[1].tobytes())
    np.testing.assert_allclose(load_scan(png), ink, atol=1 / 255 + 1e-9)
    fake = tmp_path / "jpeg_inside.png"  # as the authors' scans: JPEG bytes, .png name
    fake.write_bytes(cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    got = load_scan(fake)
    assert got.shape == (P, P) and got.dtype == np.float64
    assert np.abs(got - ink).mean() < 0.01


def test_load_scan_takes_grey_paper_as_no_ink(tmp_path, capsules):
    ink = stack(capsules)
    gray = np.round(230 * (1 - ink)).astype(np.uint8)  # grey paper at 230, ink to black
    path = tmp_path / "grey.png"
    cv2.imwrite(str(path), gray)
    got = load_scan(path)
    assert got[ink == 0].max() < 0.01
    np.testing.assert_allclose(got, ink, atol=0.01)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("blank", "is blank"),
        ("black", "ink all over"),
        ("garbage", "not a readable PNG or JPEG"),
        ("empty", "not a readable PNG or JPEG"),
        ("missing", "cannot read scan"),
    ],
)
def test_load_scan_refuses_bad_files(tmp_path, content, message):
    path = tmp_path / f"{content}.png"
    if content == "blank":
        noise = np.random.default_rng(0).integers(235, 256, (64, 64))
        cv2.imwrite(str(path), noise.astype(np.uint8))
    elif content == "black":
        cv2.imwrite(str(path), np.full((64, 64, 3), 10, np.uint8))
    elif content == "garbage":
        path.write_bytes(b"not an image at all" * 10)
    elif content == "empty":
        path.write_bytes(b"")
    with pytest.raises(TorchcalliError, match=message) as err:
        load_scan(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


# --------------------------------------------------------------------------- registration


def test_similarity_matrix_is_opencvs_rotation_about_the_box_centre():
    # shift 0: cv2.getRotationMatrix2D about the box centre, whose OpenCV pixel
    # coordinate is (P - 1) / 2 (pixel i's centre is (i + 0.5) mm_per_px)
    m = similarity_matrix((0.0, 0.0), 7.0, 1.03, SIZE, P)
    c = (P - 1) / 2
    np.testing.assert_allclose(m, cv2.getRotationMatrix2D((c, c), 7.0, 1.03), atol=1e-9)
    # counter-clockwise on the image: a point right of the centre moves up (y down)
    q = similarity_matrix((0.0, 0.0), 7.0, 1.0, SIZE, P) @ np.array([c + 50, c, 1.0])
    np.testing.assert_allclose(
        q - [c, c], [50 * math.cos(0.1222), -50 * math.sin(0.1222)], atol=0.01
    )
    # the shift moves the box centre by shift / mm_per_px pixels
    m = similarity_matrix((3.0, -1.5), 0.0, 1.0, SIZE, P)
    np.testing.assert_allclose(m @ np.array([c, c, 1.0]), [c + 3 / MM, c - 1.5 / MM], atol=1e-9)


def test_similarity_matrix_is_the_twin_scanners():
    # the twin's scanner moves the page by the numbers registration recovers
    from torchcalli.twin import scan

    args = ((1.5, -2.0), 3.0, 1.02)
    np.testing.assert_allclose(
        similarity_matrix(*args, SIZE, 200), scan.page_matrix(200, SIZE, *args), atol=1e-9
    )


@pytest.mark.parametrize(
    ("shift", "rotation", "scale", "pixels"),
    [
        ((2.5, -1.8), 3.0, 1.03, P),
        ((-3.5, 2.0), -4.0, 0.97, 320),  # a finer scan, resampled to P
        ((1.0, 3.0), 1.5, 1.01, 200),  # a coarser one
        ((0.0, 0.0), 0.0, 1.0, P),
    ],
)
def test_register_recovers_a_known_misregistration(simulated, shift, rotation, scale, pixels):
    base = cv2.resize(simulated, (pixels, pixels), interpolation=cv2.INTER_LINEAR)
    m = similarity_matrix(shift, rotation, scale, SIZE, pixels)  # the scanner
    scan = cv2.warpAffine(np.clip(base, 0, 1), m, (pixels, pixels), flags=cv2.INTER_LINEAR)
    rng = np.random.default_rng(1)
    scan = np.clip(cv2.GaussianBlur(scan, (0, 0), 1.0) + rng.normal(0, 0.05, scan.shape), 0, 1)
    reg = register(scan, simulated, SIZE, character="synthetic")
    assert np.abs(reg.shift_mm - np.array(shift)).max() < 0.15
    assert abs(reg.rotation_deg - rotation) < 0.2
    assert abs(reg.scale / scale - 1) < 0.005
    assert reg.aligned.shape == (P, P)
    assert reg.iou_after > 0.85 and reg.score > 0.9
    if shift != (0.0, 0.0):
        assert reg.iou_after > reg.iou_before + 0.2
    got = reg.matrix(pixels)
    np.testing.assert_allclose(got[:, :2], m[:, :2], atol=0.005)
    np.testing.assert_allclose(got[:, 2], m[:, 2], atol=0.3 * pixels / P)  # 0.3 px at P
    json.dumps(reg.to_dict())


def test_register_refuses_another_character():
    with pytest.raises(
        TorchcalliError, match=r"registration failed: .*is this a scan of 思\?"
    ) as e:
        register(_masks("我"), _masks("思"), SIZE, character="思")
    assert "\n" not in str(e.value)


def test_register_refuses_a_transform_out_of_bounds(simulated):
    m = similarity_matrix((6.0, 0.0), 0.0, 1.0, SIZE, P)
    scan = cv2.warpAffine(simulated, m, (P, P))
    reg = register(scan, simulated, SIZE)
    assert abs(reg.shift_mm[0] - 6.0) < 0.15
    with pytest.raises(TorchcalliError, match="max_shift_mm 4.*the simulated character"):
        register(scan, simulated, SIZE, max_shift_mm=4.0)


def test_register_reports_ecc_failure(simulated, monkeypatch):
    def diverge(*args):
        raise cv2.error("The algorithm stopped before its convergence")

    monkeypatch.setattr(registration.cv2, "findTransformECC", diverge)
    with pytest.raises(TorchcalliError, match="ECC alignment did not converge.*scan of 永"):
        register(simulated, simulated, SIZE, character="永")


@pytest.mark.parametrize(
    ("observed", "message"),
    [
        (np.zeros((P, P)), "observed has no ink"),
        (np.full((P, P), 255.0), r"ink in \[0, 1\]"),
        (np.zeros((3, P, P)), r"shape \(H, W\)"),
        (np.full((P, P), np.nan), "NaN"),
        ("scan.png", "numpy array"),
    ],
)
def test_register_checks_its_inputs(simulated, observed, message):
    with pytest.raises(TorchcalliError, match=message):
        register(observed, simulated, SIZE)


def test_register_real_scan_of_si(realdata):
    scan = load_scan(realdata / "scans" / "Si-opt-dynamic1.png")
    sim = load_scan(realdata / "si_simulation" / "simu_opt_dynamicBrush.png")
    assert scan.shape == sim.shape == (640, 640)
    reg = register(scan, sim, SIZE, character="思")
    assert reg.iou_after > reg.iou_before + 0.1
    assert reg.score > 0.75
    # measured: shift (-1.65, 1.23) mm, -0.12 deg, scale 0.972: IoU 0.54 -> 0.71
    assert np.hypot(*reg.shift_mm) < 4 and abs(reg.rotation_deg) < 2 and abs(reg.scale - 1) < 0.06
    other = load_scan(realdata / "scans" / "Wo-opt-dynamic.png")
    with pytest.raises(TorchcalliError, match="is this a scan of 思"):
        register(other, sim, SIZE, character="思")


# --------------------------------------------------------------------------- gap


def test_gap_of_the_simulation_itself_is_nil(capsules, trajectories):
    g = gap(stack(capsules), capsules, trajectories, SIZE)
    json.dumps(g)
    ch = g["character"]
    assert ch["iou"] == 1.0 and ch["missing_mm2"] == 0 and ch["extra_mm2"] == 0
    assert ch["contour_mm"] == {"mean": 0.0, "p95": 0.0} and ch["pixel_error"]["sum"] == 0
    for row in g["strokes"]:
        assert row["iou"] == 1.0 and row["missing_mm2"] == 0 and row["extra_mm2"] == 0
        assert row["width"]["ratio_mean"] == pytest.approx(1.0, abs=1e-6)


def test_gap_of_a_dilation_is_extra_only(capsules, trajectories):
    dilated = np.stack([capsule(t[:, :2], 2.5) for t in trajectories])  # by 0.5 mm
    g = gap(stack(dilated), capsules, trajectories, SIZE)
    ch = g["character"]
    assert ch["missing_mm2"] == 0 and ch["extra_mm2"] > 0 and ch["unassigned_extra_mm2"] == 0
    assert ch["contour_mm"]["mean"] == pytest.approx(0.5, abs=0.05)
    assert ch["contour_mm"]["p95"] < 0.65
    assert ch["iou"] == pytest.approx(ch["simulated_ink_mm2"] / ch["observed_ink_mm2"])
    arc = g["strokes"][1]  # the arc overlaps nothing: band 2 x 0.5 mm x 30 pi mm, two caps
    expected = 0.5 * 2 * 30 * math.pi + math.pi * (2.5**2 - 2.0**2)
    assert arc["extra_mm2"] == pytest.approx(expected, rel=0.03)
    assert arc["contour_mm"]["mean"] == pytest.approx(0.5, abs=0.05)
    assert arc["width"]["ratio_mean"] == pytest.approx(5.0 / 4.0, abs=0.02)
    for row in g["strokes"]:
        assert row["missing_mm2"] == 0 and row["extra_mm2"] > 0
        assert all(part["missing_mm2"] == 0 for part in row["parts"].values())


def test_gap_of_an_erosion_is_missing_only(capsules, trajectories):
    eroded = np.stack([capsule(t[:, :2], 1.5) for t in trajectories])
    g = gap(stack(eroded), capsules, trajectories, SIZE)
    ch = g["character"]
    assert ch["extra_mm2"] == 0 and ch["missing_mm2"] > 0
    assert ch["contour_mm"]["mean"] == pytest.approx(0.5, abs=0.05)
    arc = g["strokes"][1]
    expected = 0.5 * 2 * 30 * math.pi + math.pi * (2.0**2 - 1.5**2)
    assert arc["missing_mm2"] == pytest.approx(expected, rel=0.03)
    assert arc["missing_fraction"] == pytest.approx(expected / arc["simulated_ink_mm2"], rel=0.03)


def test_ink_of_a_thinned_stroke_stays_on_that_stroke(capsules, trajectories):
    observed = capsules.copy()
    observed[1] = capsule(trajectories[1][:, :2], 1.3)
    g = gap(stack(observed), capsules, trajectories, SIZE)
    line, arc, hook = g["strokes"]
    thin_area = 2 * 1.3 * 30 * math.pi + math.pi * 1.3**2
    assert arc["observed_ink_mm2"] == pytest.approx(thin_area, rel=0.02)
    assert arc["iou"] == pytest.approx(thin_area / arc["simulated_ink_mm2"], rel=0.03)
    assert arc["missing_mm2"] > 100 and arc["extra_mm2"] == 0
    assert arc["width"]["ratio_mean"] == pytest.approx(2.6 / 4.0, abs=0.02)
    for row in (line, hook):
        assert row["iou"] == 1.0 and row["missing_mm2"] == 0 and row["extra_mm2"] == 0


def test_extra_ink_goes_to_the_nearest_stroke_or_nowhere(capsules, trajectories):
    observed = stack(capsules)
    blob = np.zeros((P, P))
    cv2.circle(blob, (round(50 / MM), round(28.5 / MM)), 2, 1.0, -1)  # 1.5 mm below the line
    cv2.circle(blob, (round(60 / MM), round(45 / MM)), 3, 1.0, -1)  # far from every stroke
    g = gap(np.maximum(observed, blob), capsules, trajectories, SIZE)
    line, arc, hook = g["strokes"]
    assert line["extra_mm2"] > 0 and arc["extra_mm2"] == 0 and hook["extra_mm2"] == 0
    assert line["parts"]["body"]["extra_mm2"] == line["extra_mm2"]
    far = 29 * MM**2  # a filled circle of radius 3 px
    assert g["character"]["unassigned_extra_mm2"] == pytest.approx(far, rel=0.01)
    assert g["character"]["extra_mm2"] == pytest.approx(far + line["extra_mm2"])


def test_ink_removed_at_a_stroke_end_is_missing_in_end_only(capsules, trajectories):
    observed = capsules.copy()
    x = (np.arange(P) + 0.5) * MM
    observed[0][:, x > 93] = 0  # the line runs x = 20 -> 100 mm: its last 9 %
    g = gap(stack(observed), capsules, trajectories, SIZE)
    parts = g["strokes"][0]["parts"]
    assert parts["end"]["missing_mm2"] > 15
    assert parts["start"]["missing_mm2"] == parts["body"]["missing_mm2"] == 0
    assert parts["turn"]["missing_mm2"] == 0
    assert g["strokes"][0]["missing_mm2"] == parts["end"]["missing_mm2"]
    for row in g["strokes"][1:]:
        assert row["missing_mm2"] == 0 and row["extra_mm2"] == 0


def test_parts_follow_arc_length_and_turns(capsules, trajectories):
    g = gap(stack(capsules), capsules, trajectories, SIZE)
    line, arc, hook = g["strokes"]
    assert line["length_mm"] == pytest.approx(80.0, abs=0.01)
    assert line["parts"]["start"]["length_mm"] == pytest.approx(12.0, abs=0.5)
    assert line["parts"]["end"]["length_mm"] == pytest.approx(12.0, abs=0.5)
    assert line["parts"]["turn"]["length_mm"] == arc["parts"]["turn"]["length_mm"] == 0
    # the hook turns by 152 degrees at (95, 100): a turn about the corner, window 3 mm
    assert 0.5 < hook["parts"]["turn"]["length_mm"] < 3.5
    assert hook["parts"]["turn"]["simulated_ink_mm2"] > 0
    total = sum(p["simulated_ink_mm2"] for p in hook["parts"].values())
    assert total == pytest.approx(hook["simulated_ink_mm2"])


def test_width_profile_of_a_capsule_is_its_width(capsules, trajectories):
    g = gap(stack(capsules), capsules, trajectories, SIZE, width_samples=16)
    line, arc, _ = (row["width"] for row in g["strokes"])
    assert len(arc["simulated_mm"]) == 16
    np.testing.assert_allclose(arc["simulated_mm"], 4.0, atol=0.01)
    length = g["strokes"][1]["length_mm"]  # the 40-point polyline of the 30 mm arc
    assert length == pytest.approx(30 * np.pi, abs=0.05)
    np.testing.assert_allclose(arc["arc_mm"], (np.arange(16) + 0.5) / 16 * length, atol=1e-9)
    # the line crosses the hook at x = 95 mm, where the two strokes' ink merges
    clear = np.asarray(line["arc_mm"]) < 70
    np.testing.assert_allclose(np.asarray(line["simulated_mm"])[clear], 4.0, atol=0.01)


def test_width_profile_of_a_disc_brush_stroke_is_its_diameter():
    # the rasteriser (docs/how_it_works.md): a dense run of discs paints a band within
    # about 2 % of the diameter (3 mm here); at 256 px its edge is too coarse for 0.1 mm
    z, pixels = 2.5, 512
    t = torch.linspace(0, 1, 100, dtype=torch.float64)
    line = torch.stack((20 + 80 * t, 40 + 30 * t, z + 0 * t), dim=1)  # 85 mm, slanted
    config = SimpleBrushConfig()
    canvas = Canvas(SIZE, pixels)
    ink = tc.simulate([line], brush=config, canvas=canvas).numpy().astype(np.float64)
    width = 2 * float(SimpleBrush(config).radius(torch.tensor(z)))
    g = gap(ink[0], ink, line[None].numpy(), SIZE)
    np.testing.assert_allclose(g["strokes"][0]["width"]["simulated_mm"], width, atol=0.1)
    np.testing.assert_allclose(g["strokes"][0]["width"]["observed_mm"], width, atol=0.1)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"observed": np.zeros((P + 1, P + 1))}, "share P x P"),
        ({"trajectory": np.zeros((2, 10, 3))}, "2 strokes but simulated_strokes has 3"),
        ({"trajectory": np.zeros((3, 10, 2))}, r"\(S, M, 3\)"),
        ({"size_mm": -1.0}, "size_mm"),
        ({"end_fraction": 0.7}, "end_fraction"),
    ],
)
def test_gap_checks_its_inputs(capsules, trajectories, change, message):
    args = {
        "observed": stack(capsules),
        "simulated_strokes": capsules,
        "trajectory": trajectories,
        "size_mm": SIZE,
    }
    args.update(change)
    with pytest.raises(TorchcalliError, match=message):
        gap(**args)


# --------------------------------------------------------------------------- pictures


def test_overlay_map_colours_extra_green_and_missing_red(capsules):
    sim = stack(capsules)
    observed = sim.copy()
    observed[capsules[1] > 0.5] = 0.0  # the arc was not written
    observed[200:210, 10:20] = 1.0  # a blot
    img = overlay_map(observed, sim)
    assert img.shape == (P, P, 3) and img.dtype == np.uint8
    assert tuple(img[205, 15]) == (0, 170, 0)  # green: observed, not simulated
    v, u = np.argwhere(capsules[1] > 0.9)[0]
    assert tuple(img[v, u]) == (0, 0, 220)  # red: simulated, not observed


@pytest.fixture(scope="module")
def thinned_gap(capsules, trajectories) -> dict:
    """The gap of the three strokes with the arc (stroke 2) written thinner."""
    observed = capsules.copy()
    observed[1] = capsule(trajectories[1][:, :2], 1.3)
    return gap(stack(observed), capsules, trajectories, SIZE)


def _near(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    return np.abs(img.astype(int) - bgr).max(axis=-1) <= tol


def test_stroke_error_chart_numbers_strokes_from_1(thinned_gap, tmp_path):
    g = thinned_gap
    assert [row["index"] for row in g["strokes"]] == [0, 1, 2]  # gap counts from 0 ...
    (ax,) = stroke_error_figure(g).axes
    # ... the report's tables and the chart from 1
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "3"]
    np.testing.assert_allclose(ax.get_xticks(), [0, 1, 2])
    missing, extra = ax.patches[:3], ax.patches[3:]  # a bar pair centred on each label
    np.testing.assert_allclose([b.get_x() + b.get_width() / 2 for b in missing], [-0.2, 0.8, 1.8])
    np.testing.assert_allclose([b.get_x() + b.get_width() / 2 for b in extra], [0.2, 1.2, 2.2])
    assert [b.get_height() for b in missing] == pytest.approx(
        [r["missing_mm2"] for r in g["strokes"]]
    )
    assert ax.get_xlabel() == "stroke" and "mm²" in ax.get_ylabel()

    chart = stroke_error_chart(g)
    assert chart.shape == (320, 260, 3) and chart.dtype == np.uint8  # BGR, as cv2 writes it
    assert stroke_error_chart(g, height=200).shape == (200, 260, 3)
    many = {"strokes": [dict(r, index=i) for i, r in enumerate(g["strokes"] * 3)]}
    assert stroke_error_chart(many).shape == (320, 72 + 44 * 9, 3)  # 44 px a stroke
    red = np.all(chart == (0, 0, 220), axis=-1)  # the overlay's red, BGR
    assert red.sum() > 2000  # the thinned arc's missing bar (and the legend's swatch)
    cols = np.nonzero(red.any(axis=0))[0]
    assert 0.4 * 260 < cols.mean() < 0.7 * 260  # above the middle label, "2"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["missing", "extra"]
    assert (chart < 128).all(axis=-1).sum() > 300  # dark text: labels, ticks, title
    path = tmp_path / "strokes.png"
    assert cv2.imwrite(str(path), chart)
    np.testing.assert_array_equal(cv2.imread(str(path)), chart)
    with pytest.raises(TorchcalliError, match="gap"):
        stroke_error_chart({"character": {}})
    with pytest.raises(TorchcalliError, match="height"):
        stroke_error_chart(g, height=100)


def test_width_chart_titles_each_panel_from_stroke_1(thinned_gap, tmp_path):
    g = thinned_gap
    fig = width_figure(g)
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert [t.split("   ")[0] for t in titles] == ["stroke 1", "stroke 2", "stroke 3"]
    assert titles[1].endswith("obs/sim 0.65")  # the arc, 2.6 mm wide of 4 mm
    for ax, row in zip(fig.axes, g["strokes"], strict=True):
        observed, simulated = ax.get_lines()
        np.testing.assert_allclose(simulated.get_xdata(), row["width"]["arc_mm"])
        np.testing.assert_allclose(observed.get_ydata(), row["width"]["observed_mm"])
        assert ax.get_xlim() == pytest.approx((0.0, row["length_mm"]))
        assert [t.get_text() for t in ax.get_xticklabels()][0] == "0"

    chart = width_chart(g)
    assert chart.shape == (24 + 140, 3 * 240, 3) and chart.dtype == np.uint8
    # each stroke's panel shows its simulated (blue) and observed (green) profile
    for k in range(3):
        panel = chart[24:, k * 240 : (k + 1) * 240]
        assert _near(panel, (200, 120, 0)).sum() > 100, k
        assert _near(panel, (0, 170, 0)).sum() > 100, k
    five = {"strokes": [dict(r, index=i) for i, r in enumerate(g["strokes"] + g["strokes"][:2])]}
    assert width_chart(five).shape == (24 + 2 * 140, 4 * 240, 3)  # four to a row
    titles = [ax.get_title(loc="left").split("   ")[0] for ax in width_figure(five).axes]
    assert titles == [f"stroke {k}" for k in range(1, 6)]
    assert width_chart(g, panel=(150, 97)).shape == (24 + 97, 3 * 150, 3)
    path = tmp_path / "widths.png"
    assert cv2.imwrite(str(path), chart)
    np.testing.assert_array_equal(cv2.imread(str(path)), chart)
    with pytest.raises(TorchcalliError, match="panel"):
        width_chart(g, panel=(100, 60))


def test_sample_reads_the_ink_field_at_the_new_pixel_centres():
    """The rasteriser samples its ink field at pixel centres on every raster; a scan
    brought onto the diagnosis raster is read the same way, so that the model and a
    perfect scan of it agree there. An area average would soften every edge by the
    coarse pixel's box, a gap the effects would be fitted to close."""
    from torchcalli.brush import build_brush
    from torchcalli.brush.config import DynamicBrushConfig
    from torchcalli.simulate import simulate

    t = torch.linspace(0, 1, 60, dtype=torch.float64)
    line = torch.stack((20 + 80 * t, 40 + 30 * t, 2 + 0.5 * t), dim=1)
    brush = build_brush(DynamicBrushConfig())
    fine, coarse = (
        simulate([line], brush, Canvas(size_mm=SIZE, pixels=n))[0].numpy() for n in (512, 128)
    )
    sampled, averaged = sample(fine, 128), resample(fine, 128)
    assert sampled.shape == (128, 128) and 0.0 <= sampled.min() and sampled.max() <= 1.0
    err_sampled = float(((sampled - coarse) ** 2).sum())
    err_averaged = float(((averaged - coarse) ** 2).sum())
    assert err_sampled < 0.35 * err_averaged, (err_sampled, err_averaged)
    # a linear ramp is read exactly at the centres
    ramp = np.tile(np.linspace(0.0, 1.0, 512), (512, 1))
    centres = ((np.arange(128) + 0.5) * 4 - 0.5) / 511
    np.testing.assert_allclose(sample(ramp, 128)[0], centres, atol=1e-6)
    assert sample(coarse, 128) is coarse


def test_a_stroke_that_starts_late_and_ends_short_is_measured_so(capsules, trajectories):
    # the arc (radius 30 mm about (60, 60)) without its first 3 mm and its last 5 mm
    angle = np.linspace(3.0 / 30.0, np.pi - 5.0 / 30.0, 200)
    trimmed = np.stack((60 + 30 * np.cos(angle), 60 + 30 * np.sin(angle)), axis=1)
    observed = capsules.copy()
    observed[1] = capsule(trimmed, 2.0)
    g = gap(stack(observed), capsules, trajectories, SIZE)
    line, arc, hook = g["strokes"]
    # the percentile of a round cap's pixels moves with the cap: within a pixel (0.47 mm)
    assert arc["start_late_mm"] == pytest.approx(3.0, abs=0.3)
    assert arc["end_short_mm"] == pytest.approx(5.0, abs=0.3)
    for row in (line, hook):  # unchanged strokes start and end where they were simulated
        assert abs(row["start_late_mm"]) < 0.05 and abs(row["end_short_mm"]) < 0.05


def test_width_response_of_strokes_thinned_as_the_authors_scans_is_found():
    # real width about 0.77 w + 0.83 mm of the simulated w (the authors' scans)
    widths = np.array([3.0, 4.0, 6.0])
    t = np.linspace(0.0, 1.0, 40)
    lines = [np.stack((20 + 80 * t, y + 10 * t, 0 * t + 2), axis=1) for y in (20, 50, 80)]
    sim = np.stack([capsule(p[:, :2], w / 2) for p, w in zip(lines, widths, strict=True)])
    thin = 0.77 * widths + 0.83
    obs = np.stack([capsule(p[:, :2], w / 2) for p, w in zip(lines, thin, strict=True)])
    g = gap(stack(obs), sim, lines, SIZE)
    for row, w, w_obs in zip(g["strokes"], widths, thin, strict=True):
        assert row["width"]["simulated_mean_mm"] == pytest.approx(w, rel=0.05)
        assert row["width"]["observed_mean_mm"] == pytest.approx(w_obs, rel=0.05)
    fit = width_response(g["strokes"])
    assert fit["strokes"] == 3
    assert fit["slope"] == pytest.approx(0.77, abs=0.05)
    assert fit["offset_mm"] == pytest.approx(0.83, abs=0.2)
    same = width_response(gap(stack(sim), sim, lines, SIZE)["strokes"])
    assert same["slope"] == pytest.approx(1.0, abs=1e-6) and abs(same["offset_mm"]) < 1e-5
    assert width_response(g["strokes"][:2]) is None  # two strokes: no line to fit
