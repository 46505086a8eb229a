"""The gap of several scans taken apart (torchcalli.sim2real.decompose, diagnose.py scans=)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import REPO
from tests.test_output_locations import tree
from torchcalli.sim2real import decompose
from torchcalli.sim2real.scan import load_scan, resample

P, SIZE_MM = 128, 120.0
#: Strokes of the synthetic character: (x0, y0, x1, y1) px, 8 px wide; a frame and three inside.
STROKES = [
    (20, 20, 108, 20),
    (20, 108, 108, 108),
    (20, 36, 20, 92),
    (108, 36, 108, 92),
    (44, 40, 44, 88),
    (84, 40, 84, 88),
    (56, 64, 72, 64),
]
#: The offset every execution shares (dx, dy px per stroke): the frame squeezed in y and
#: stretched in x, which no similarity transform (a registration) undoes ...
FIXED = {0: (0, 2), 1: (0, -2), 2: (-2, 0), 3: (2, 0)}
#: ... and the one execution k adds: stroke 4 + k moves 4 px across itself.
RANDOM = [{4: (4, 0)}, {5: (-4, 0)}, {6: (0, 4)}]


def draw(offsets: dict) -> np.ndarray:
    """(P, P) ink of the strokes, stroke s moved by offsets[s] = (dx, dy) px."""
    img = np.zeros((P, P), np.uint8)
    for s, (x0, y0, x1, y1) in enumerate(STROKES):
        dx, dy = offsets.get(s, (0, 0))
        cv2.line(img, (x0 + dx, y0 + dy), (x1 + dx, y1 + dy), 255, 8)
    return img / 255.0


def scanned(ink: np.ndarray, rng: np.random.Generator, flip: float = 0.05) -> np.ndarray:
    """A scan of a sheet: pixels within 2 px of an ink edge flipped with probability ``flip``."""
    mask = (ink > 0.5).astype(np.uint8)
    kernel = np.ones((5, 5), np.uint8)
    band = cv2.dilate(mask, kernel) != cv2.erode(mask, kernel)
    flips = band & (rng.random(ink.shape) < flip)
    return np.where(flips, 1.0 - ink, ink)


@pytest.fixture(scope="module")
def synthetic():
    """Three executions of the strokes, a rescan of the first, the page moved 3 px."""
    rng = np.random.default_rng(0)
    sim = draw({})
    repeated = draw(FIXED)
    sheets = [draw(FIXED | r) for r in RANDOM]
    scans = [scanned(x, rng) for x in sheets]
    rescan = scanned(sheets[0], rng)
    area = float((sim > 0.5).sum())
    d = decompose.disagreement
    truth = {
        "systematic": d(repeated, sim, area),
        "random": float(np.mean([d(x, repeated, area) for x in sheets])),
        "measurement": float(np.mean([d(s, x, area) for s, x in zip(scans, sheets, strict=True)])),
    }

    def page(x: np.ndarray) -> np.ndarray:  # the sheet lay 3 px right and 3 px low
        return np.roll(x, (3, 3), axis=(0, 1))

    truth["registration"] = float(np.mean([d(page(s), sim, area) - d(s, sim, area) for s in scans]))
    return sim, [page(s) for s in scans], page(rescan), truth


def test_synthetic_parts_are_recovered_within_20_percent(synthetic):
    sim, scans, rescan, truth = synthetic
    raw, registered, _ = decompose.register_scans([*scans, rescan], sim, SIZE_MM)
    got = decompose.decompose(sim, raw[:3], registered[:3], [0, 1, 2], registered[[0, 3]][None])
    for part, want in truth.items():
        assert got.to_dict()[part] == pytest.approx(want, rel=0.2), (part, got, truth)
    assert 0 < got.ceiling_iou < 1


def test_parts_add_up_to_the_gap(synthetic):
    sim, scans, rescan, _ = synthetic
    raw, registered, _ = decompose.register_scans([*scans, rescan], sim, SIZE_MM)
    for sheets, rescans in (([0, 1, 2], registered[[0, 3]][None]), ([0, 1, 2], None)):
        got = decompose.decompose(sim, raw[:3], registered[:3], sheets, rescans).to_dict()
        parts = [got[k] for k in decompose.PARTS if got[k] is not None]
        assert sum(parts) == pytest.approx(got["gap"], abs=1e-12)
        assert sum(v for v in got["shares"].values() if v is not None) == pytest.approx(1.0)
    one = decompose.decompose(sim, raw[:1], registered[:1], [0]).to_dict()
    assert one["random"] is None and one["measurement"] is None and one["ceiling_iou"] is None
    assert one["registration"] + one["systematic"] == pytest.approx(one["gap"], abs=1e-12)
    same = decompose.decompose(sim, sim[None], sim[None], [0]).to_dict()
    assert same["gap"] == 0 and set(same["shares"].values()) == {None}
    json.dumps(same, allow_nan=False)  # plain JSON where there is no gap to share


def test_the_scans_of_one_sheet_are_one_execution(tmp_path):
    a, b, c = (tmp_path / f"{k}.png" for k in "abc")
    entry = decompose.Entry("思", tmp_path / "sim.png", None, (a, b, c), ((a, c),), "e")
    assert entry.sheets() == [0, 1, 0]


# --------------------------------------------------------------------------- the script


def script(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(REPO / "scripts" / "diagnose.py"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


def _png(path: Path, ink: np.ndarray) -> str:
    cv2.imwrite(str(path), np.round(255 * (1 - ink)).astype(np.uint8))
    return path.name


@pytest.fixture(scope="module")
def folder(tmp_path_factory, synthetic):
    """The synthetic simulation and scans as PNGs, a scan of another character and a wide one."""
    root = tmp_path_factory.mktemp("scans")
    sim, scans, rescan, _ = synthetic
    _png(root / "sim.png", sim)
    for k, s in enumerate(scans):
        _png(root / f"scan{k}.png", s)
    _png(root / "rescan0.png", rescan)
    other = np.zeros((P, P))
    cv2.circle(other, (64, 64), 40, 1.0, 8)
    _png(root / "other.png", other)
    _png(root / "big.png", cv2.resize(scans[1], (2 * P, 2 * P)))
    _png(root / "wide.png", cv2.resize(scans[1], (P + 20, P)))
    return root


def _yaml(root: Path, text: str) -> str:
    (root / "scans.yaml").write_text(text, encoding="utf-8")
    return "scans=scans.yaml"


GOOD = (
    "entries:\n  - char: 思\n    simulated: sim.png\n"
    "    observed: [scan0.png, scan1.png, scan2.png]\n"
)


def test_the_script_writes_the_decomposition(folder, tmp_path):
    out = tmp_path / "out"
    rescans = "    rescans: [[scan0.png, rescan0.png]]\n"
    done = script(_yaml(folder, GOOD + rescans), f"out_dir={out}", "fit=false", cwd=folder)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "diagnosis.json").read_text(encoding="utf-8"))
    (entry,) = report["entries"]
    dec = entry["decomposition"]
    assert entry["char"] == "思" and dec["sheets"] == 3 and dec["measurement"] > 0
    assert sum(dec[k] for k in decompose.PARTS) == pytest.approx(dec["gap"], abs=1e-9)
    assert (out / "report.md").read_text(encoding="utf-8").count("| 思 |") == 1
    assert (out / "decomposition.png").is_file()


@pytest.mark.parametrize(
    "text, needle",
    [
        (GOOD.replace("scan2.png", "other.png"), "registration failed"),  # another character
        (GOOD.replace("scan2.png", "big.png"), "one size"),  # another size
        (GOOD.replace("scan2.png", "wide.png"), "crop it to the square"),  # another aspect
        (
            GOOD.replace("[scan0.png, scan1.png, scan2.png]", "scan0.png")
            + "    rescans: [[scan0.png, rescan0.png]]\n",
            "at least two executions",
        ),
        (GOOD.replace("char: 思\n    ", ""), "needs char"),
        ("entries: [char: 思\n", "not valid YAML"),
        ("", "must hold 'entries"),
    ],
    ids=[
        "other-character",
        "other-size",
        "other-aspect",
        "one-scan-rescans",
        "no-char",
        "bad-yaml",
        "empty",
    ],
)
def test_bad_scans_are_one_line_and_nothing_written(folder, text, needle):
    arg = _yaml(folder, text)
    before = tree(folder)
    done = script(arg, "out_dir=out", cwd=folder)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], done.stderr
    assert tree(folder) == before


def test_the_shorthand_takes_a_list_of_scans(folder, tmp_path):
    out = tmp_path / "out"
    args = ("char=思", "simulated=sim.png", "observed=[scan0.png,scan1.png]", f"out_dir={out}")
    done = script(*args, "fit=false", cwd=folder)
    assert done.returncode == 0, done.stderr
    (entry,) = json.loads((out / "diagnosis.json").read_text(encoding="utf-8"))["entries"]
    assert entry["decomposition"]["sheets"] == 2 and entry["decomposition"]["measurement"] is None


# --------------------------------------------------------------------------- the authors' scans


def test_the_authors_scans_of_si_add_up(realdata):
    sim = resample(load_scan(realdata / "si_simulation" / "simu_opt_dynamicBrush.png"), 512)
    names = ["Si-opt-dynamic1", "Si-opt-dynamic2", "Si-opt-dynamic3"]
    scans = [load_scan(realdata / "scans" / f"{n}.png") for n in names]
    raw, registered, _ = decompose.register_scans(scans, sim, SIZE_MM, character="思")
    got = decompose.decompose(sim, raw[:2], registered[:2], [0, 1], registered[[0, 2]][None])
    d = got.to_dict()
    assert sum(d[k] for k in decompose.PARTS) == pytest.approx(d["gap"], abs=1e-9)
    assert 0 < d["ceiling_iou"] < 1 and d["measurement"] > 0


def test_the_table_names_the_effects_short_of_a_verdict():
    """A scan whose effects shrink the gap by less than a verdict needs still shows them."""
    from torchcalli.sim2real.report import _verdict

    registration = {"primary": "registration", "effects": ["registration"]}
    short = {"effects": ["ink_depletion", "touch_down"], "heldout_shrink": 0.14}
    assert _verdict({"verdict": registration, "reached": short}) == (
        "registration (short: ink_depletion+touch_down 14 %)"
    )
    named = {"primary": "lift", "effects": ["lift", "registration"]}
    row = {"verdict": named, "heldout_shrink": 0.31, "reached": short | {"effects": ["lift"]}}
    assert _verdict(row) == "lift + registration (31 %)"
    assert _verdict({"verdict": registration, "reached": None}) == "registration"
