"""Bad input files and data values (issue 31): each refused in one line, before any work.

Cases: 8 deeply nested JSON; 12 errors that printed more than one line (torch's
warning, libpng's, numpy's advice) and a byte order mark; 13 trajectories far off
the sheet; 16 a stroke of 200,000 samples; 17 scans that are not square or grey,
and result files whose fields have the wrong types or values.
"""

from __future__ import annotations

import io
import json
import math
import pickle
import subprocess
import sys
import warnings

import cv2
import numpy as np
import pytest
import torch

import torchcalli as tc
from tests.conftest import REPO
from tests.reference import relax_dense
from torchcalli import pipeline
from torchcalli.brush import DynamicBrush
from torchcalli.chars import EMBEDDED_DIR, load_character
from torchcalli.config import to_app_config
from torchcalli.errors import TorchcalliError
from torchcalli.io import INCOMPLETE, load_torch, load_trajectory
from torchcalli.optimize import Result

FAST = {"optimize": {"enabled": False}, "tensorboard": False, "canvas": {"eval_pixels": 128}}
DEEP = "[" * 100_000 + "]" * 100_000


def script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / name), *args],
        capture_output=True,
        text=True,
        cwd=REPO,
    )


def one_error_line(done: subprocess.CompletedProcess) -> str:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory of 一 without the solve (result.pt, trajectory.json)."""
    out = tmp_path_factory.mktemp("run")
    pipeline.run(to_app_config({"char": "一", **FAST}), out)
    return out


def _char_json(char: str = "一") -> str:
    return (EMBEDDED_DIR / f"{char}.json").read_text(encoding="utf-8")


# --------------------------------------------------------------------------- 8: nesting


def test_8_deeply_nested_json_is_one_line_naming_the_file(tmp_path):
    traj = tmp_path / "deep.json"
    traj.write_text('{"strokes": ' + DEEP + "}", encoding="utf-8")
    with pytest.raises(TorchcalliError, match="nested too deeply") as exc:
        load_trajectory(traj)
    assert str(traj) in str(exc.value) and "\n" not in str(exc.value)
    folder = tmp_path / "chars"
    folder.mkdir()
    (folder / "一.json").write_text('{"strokes": ' + DEEP + "}", encoding="utf-8")
    with pytest.raises(TorchcalliError, match=r"一\.json: corrupt character file"):
        load_character("一", source=folder)
    graphics = tmp_path / "graphics.txt"
    graphics.write_text('{"character": "一", "strokes": ' + DEEP + "}\n", encoding="utf-8")
    with pytest.raises(TorchcalliError, match=r"graphics.txt:1: corrupt"):
        load_character("一", source=graphics)
    # optimize.py's job: refused before it starts, no run directory (and no marker) left
    out = tmp_path / "run"
    out.mkdir()
    with pytest.raises(TorchcalliError, match="nested too deeply"):
        pipeline.run(to_app_config({"char": "一", "data": {"source": str(folder)}, **FAST}), out)
    assert not out.exists()


def test_8_simulate_script_on_deep_json(tmp_path):
    traj = tmp_path / "deep.json"
    traj.write_text('{"strokes": ' + DEEP + "}", encoding="utf-8")
    done = script("simulate.py", f"trajectory={traj}", f"out={tmp_path / 'o.png'}")
    assert "nested too deeply" in one_error_line(done)
    assert not (tmp_path / "o.png").exists()


# --------------------------------------------------------------------------- 12: one line


class _Foreign:  # pickled by reference: the safe loader refuses it
    pass


def test_12_plain_pickle_is_refused_without_torch_warning(tmp_path):
    path = tmp_path / "plain.pt"
    path.write_bytes(pickle.dumps({"trajectory": _Foreign()}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(TorchcalliError, match="not a readable torch file"):
            load_torch(path)
    assert [str(w.message) for w in caught] == []
    done = script("simulate.py", f"trajectory={path}", f"out={tmp_path / 'o.png'}")
    assert str(path) in one_error_line(done)


def test_12_damaged_png_scan_prints_nothing_but_the_error(tmp_path, capfd):
    from torchcalli.sim2real.scan import load_scan

    page = np.full((256, 256), 255, np.uint8)
    page[100:150, 30:220] = 0
    data = cv2.imencode(".png", page)[1].tobytes()
    broken = data[:60] + b"\xff" * 40 + data[100:]
    for name, damaged in (("short.png", data[: len(data) // 2]), ("bad.png", broken)):
        (tmp_path / name).write_bytes(damaged)
        with pytest.raises(TorchcalliError, match="not a readable PNG"):
            load_scan(tmp_path / name)
    assert capfd.readouterr().err == ""  # libpng's "Read Error" was dropped


def test_12_broken_program_npz_does_not_advise_an_unsafe_load(tmp_path):
    from torchcalli.robot.export import load_joint_trajectory

    path = tmp_path / "program.npz"
    path.write_bytes(pickle.dumps({"q": 1}))
    with pytest.raises(TorchcalliError, match="cannot read the robot program") as exc:
        load_joint_trajectory(path, ("j1",))
    assert "allow_pickle" not in str(exc.value) and "unsafely" not in str(exc.value)
    buf = io.BytesIO()
    np.savez(buf, t=np.array([object()], dtype=object))
    path.write_bytes(buf.getvalue())
    with pytest.raises(TorchcalliError, match="cannot read the robot program"):
        load_joint_trajectory(path, ("j1",))


def test_12_a_byte_order_mark_is_accepted(tmp_path):
    from torchcalli.data.build import resolve_chars

    chars = tmp_path / "chars.txt"
    chars.write_text("\ufeff一二\n", encoding="utf-8")
    assert resolve_chars(str(chars)) == ["一", "二"]
    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "一.json").write_text("\ufeff" + _char_json(), encoding="utf-8")
    assert len(load_character("一", source=folder)) == 1
    record = json.loads(_char_json())
    graphics = tmp_path / "graphics.txt"
    graphics.write_text("\ufeff" + json.dumps({"character": "一", **record}) + "\n", "utf-8")
    assert len(load_character("一", source=graphics)) == 1


# --------------------------------------------------------------------------- 13: off the sheet


def test_13_write_twin_refuses_a_scaled_trajectory_before_planning(run_dir, monkeypatch):
    from torchcalli.robot import export
    from torchcalli.twin import write_twin

    result = Result.load(run_dir / "result.pt")
    scaled = Result(**{**result.to_dict(), "trajectory": result.trajectory * 1e6})

    def plan(*args, **kwargs):
        raise AssertionError("planned before the trajectory was checked")

    monkeypatch.setattr(export, "plan_character", plan)
    with pytest.raises(TorchcalliError, match="leaves the sheet") as exc:
        write_twin(scaled)
    assert "-30 to 150 mm" in str(exc.value) and "robot.paper.size_mm" in str(exc.value)


def test_13_build_program_refuses_strokes_off_the_sheet():
    from torchcalli.robot.config import RobotConfig
    from torchcalli.robot.program import build_program

    stroke = torch.tensor([[20.0, 30.0, 2.0], [1e4, 30.0, 2.0]], dtype=torch.float64)
    with pytest.raises(TorchcalliError, match="leaves the sheet in stroke 0"):
        build_program([stroke], RobotConfig())


@pytest.mark.parametrize(
    ("point", "message"),
    [((1e30, 0.0, 1.0), "x, y must be within"), ((10.0, 10.0, 1e6), "z .* must be within")],
)
def test_13_list_form_checks_what_the_tensor_form_checks(point, message):
    stroke = torch.tensor([point, (20.0, 20.0, 1.0)])
    with pytest.raises(TorchcalliError, match=message):
        tc.simulate(stroke[None])  # the tensor form
    with pytest.raises(TorchcalliError, match="stroke 0: " + message):
        tc.simulate([stroke])


def test_13_simulate_script_on_far_points(tmp_path):
    traj = tmp_path / "far.json"
    traj.write_text(json.dumps({"strokes": [[[1e30, 0, 1], [0, 0, 1]]]}), encoding="utf-8")
    done = script("simulate.py", f"trajectory={traj}", f"out={tmp_path / 'o.png'}")
    assert "x, y must be within" in one_error_line(done)
    assert not (tmp_path / "o.png").exists()


# --------------------------------------------------------------------------- 16: long strokes


@pytest.mark.parametrize("k", [0.0, 0.5, 0.93])
@pytest.mark.parametrize("m", [2, 7, 50])
@pytest.mark.parametrize("block", [1, 3, 256])
def test_16_blocked_relaxation_equals_the_dense_one(k, m, block):
    brush = DynamicBrush()
    gen = torch.Generator().manual_seed(m)
    target = torch.rand(3, m, dtype=torch.float64, generator=gen).requires_grad_()
    start = torch.rand(3, dtype=torch.float64, generator=gen).requires_grad_()
    got = brush._relax(target, start, k, block=block)
    want = relax_dense(target, start, k)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    weights = torch.rand(3, m, dtype=torch.float64, generator=gen)
    g_got = torch.autograd.grad((got * weights).sum(), (target, start))
    g_want = torch.autograd.grad((want * weights).sum(), (target, start))
    for a, b in zip(g_got, g_want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    if m == 7:
        assert torch.autograd.gradcheck(
            lambda t, s: brush._relax(t, s, k, block=block), (target, start)
        )


def test_16_a_stroke_of_200000_samples_relaxes_in_linear_memory():
    from scipy.signal import lfilter

    brush = DynamicBrush()
    k = brush.inertia_width
    target = torch.rand(1, 200_000, dtype=torch.float64)
    start = torch.tensor([0.3], dtype=torch.float64)
    got = brush._relax(target, start, k)  # the (M, M) matrix was 320 GB
    # the recurrence itself, s_i = k s_(i-1) + (1 - k) t_i, by scipy's linear filter
    rest, _ = lfilter([1 - k], [1, -k], target[0, 1:].numpy(), zi=[k * 0.3])
    np.testing.assert_allclose(got[0].numpy(), np.concatenate(([0.3], rest)), rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- 17: scans, results


def _scan(path, gray: np.ndarray):
    cv2.imwrite(str(path), gray.astype(np.uint8))
    return path


def test_17_a_scan_far_from_square_is_refused(tmp_path):
    from torchcalli.sim2real.scan import load_scan

    page = np.full((100, 2000), 255, np.uint8)
    page[40:60, 100:1900] = 0
    with pytest.raises(TorchcalliError, match=r"2000 x 100 px: crop it to the square") as exc:
        load_scan(_scan(tmp_path / "wide.png", page))
    assert "\n" not in str(exc.value)
    page = np.full((1000, 1015), 255, np.uint8)  # within 2 %: a hand-cropped box
    page[400:600, 100:900] = 0
    assert load_scan(_scan(tmp_path / "ok.png", page)).shape == (1000, 1015)


def test_17_a_grey_sheet_reads_as_ink_0(tmp_path):
    from torchcalli.sim2real.scan import load_scan

    with pytest.raises(TorchcalliError, match="is blank"):  # grey paper, nothing written
        load_scan(_scan(tmp_path / "grey.png", np.full((64, 64), 121)))
    page = np.full((64, 64), 121)
    page[20:40, 10:50] = 0
    ink = load_scan(_scan(tmp_path / "written.png", page))
    assert ink[0, 0] == 0.0 and ink[30, 30] == 1.0


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("char", 19968, "'char' must be the character"),
        ("metrics", "{}", "'metrics' must be a dict"),
        ("breaks", ((0.0, 0.7, 0.4, 1.0),), "'breaks' of stroke 1 must rise"),
        ("times", "nan", "'times' contains NaN"),
        ("times", "back", "'times' must not decrease"),
        ("orders", "float", "'orders' must hold whole numbers"),
        ("trajectory", "short", "'trajectory' has shape"),
        ("brush", {"kind": "felt"}, "unknown brush 'felt'"),
        ("brush", {"kind": "dynamic", "inertia_width": 2.0}, "brush.inertia_width"),
        ("schedule", {"dipped": [True, True], "write_speed_mm_s": 20.0}, "covers 2 strokes"),
        ("schedule", {"dipped": "yes"}, "not a writing schedule"),
    ],
)
def test_17_result_fields_are_checked(run_dir, tmp_path, key, value, message):
    data = torch.load(run_dir / "result.pt", weights_only=True)
    if value == "nan":
        value = data[key].clone()
        value[0, 3] = math.nan
    elif value == "back":
        value = data[key].flip(1)
    elif value == "float":
        value = data[key].double()
    elif value == "short":
        value = data[key][:, :, :2]
    data[key] = value
    torch.save(data, tmp_path / "result.pt")
    with pytest.raises(TorchcalliError, match=message) as exc:
        Result.load(tmp_path / "result.pt")
    assert str(tmp_path / "result.pt") in str(exc.value) and "\n" not in str(exc.value)


def test_17_a_whole_result_still_loads(run_dir):
    result = Result.load(run_dir / "result.pt")
    assert result.char == "一" and not (run_dir / INCOMPLETE).exists()
