"""torchcalli.simulate: strokes -> ink, the fast Jacobian, and scripts/simulate.py."""

from __future__ import annotations

import json
import math
import os
import runpy
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torch.func import jacfwd

from tests.conftest import REPO
from tests.reference import rasterize_dense
from torchcalli.brush import DynamicBrushConfig, SimpleBrushConfig, build_brush
from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.render import SplatConfig, footprint_splats
from torchcalli.simulate import render_jacobian, render_points, simulate
from torchcalli.traj import OrderBatch

F64 = torch.float64
BRUSHES = {"dynamic": DynamicBrushConfig(), "simple": SimpleBrushConfig()}


def curve(m: int, *, x0: float, y0: float, z: float, dtype=F64) -> torch.Tensor:
    """(M, 3) mm: a gentle arc pressed to depth z, lifting over its last fifth."""
    t = torch.linspace(0, 1, m, dtype=dtype)
    depth = z * torch.clamp((1 - t) / 0.2, max=1.0)
    return torch.stack((x0 + 30 * t, y0 + 12 * t**2, depth), dim=-1)


def order_problems(dtype=F64):
    """Three problems of orders 3, 5, 4 (padded to 5) on M = 14 samples."""
    batch = OrderBatch.build([3, 5, 4], 14, dtype=dtype)
    g = torch.Generator().manual_seed(0)
    nodes = torch.zeros(3, 3, 6, dtype=dtype)
    for b, n in enumerate([3, 5, 4]):
        tau = (1 - torch.cos(math.pi * torch.arange(n + 1, dtype=dtype) / n)) / 2
        nodes[b, 0, : n + 1] = 3 + 12 * tau + 0.5 * torch.rand(n + 1, generator=g, dtype=dtype)
        nodes[b, 1, : n + 1] = 4 + 8 * tau**2 + 0.5 * torch.rand(n + 1, generator=g, dtype=dtype)
        nodes[b, 2, : n + 1] = 1.5 + 2 * torch.rand(n + 1, generator=g, dtype=dtype)
    # padded entries hold junk: they must not matter
    nodes[0, :, 4:] = 7.0
    nodes[2, :, 5:] = -3.0
    return nodes, batch


def reference_jacobian(nodes, batch, brush, canvas, cfg, init_state=None):
    """torch.func.jacfwd of the whole composition with the dense rasteriser, per problem."""
    b = nodes.shape[0]

    def image(x):
        fp, _ = brush.footprints(batch.dense(x), init_state)
        return rasterize_dense(footprint_splats(fp, cfg), canvas, cfg).reshape(b, -1)

    full = jacfwd(image)(nodes)  # (B, HW, B, 3, N+1)
    return torch.stack([full[i, :, i].reshape(full.shape[1], -1) for i in range(b)])


@pytest.mark.parametrize("kind", ["dynamic", "simple"])
def test_render_jacobian_equals_jacfwd_reference(kind):
    brush = build_brush(BRUSHES[kind])
    canvas = Canvas(size_mm=20.0, pixels=20)
    cfg = SplatConfig()
    nodes, batch = order_problems()
    images, jac = render_jacobian(nodes, batch, brush, canvas, splat=cfg)
    torch.testing.assert_close(
        images, render_points(batch.dense(nodes), brush, canvas, splat=cfg), atol=1e-12, rtol=0
    )
    ref = reference_jacobian(nodes, batch, brush, canvas, cfg)
    assert jac.shape == (3, 400, 18)
    assert ref.abs().max() > 0.1
    torch.testing.assert_close(jac, ref, atol=1e-10, rtol=1e-8)
    padded = ~batch.mask.unsqueeze(1).expand(3, 3, 6).reshape(3, 18)
    assert padded.sum() == 9
    assert jac.permute(0, 2, 1)[padded].abs().max() == 0


def test_compact_jacobian_holds_every_nonzero_entry():
    """The compact Jacobian's rows are the dense one's wherever that is nonzero."""
    brush = build_brush(DynamicBrushConfig())
    canvas = Canvas(size_mm=40.0, pixels=40)  # the strokes cover a part of it
    cfg = SplatConfig()
    nodes, batch = order_problems()
    images, dense = render_jacobian(nodes, batch, brush, canvas, splat=cfg)
    images_c, jac, pixels = render_jacobian(nodes, batch, brush, canvas, splat=cfg, compact=True)
    assert torch.equal(images_c, images)
    b, r, c = jac.shape
    assert pixels.shape == (b, r) and r < 1600
    back = torch.zeros(b, 1601, c, dtype=jac.dtype)
    back.scatter_(1, pixels[..., None].expand(b, r, c), jac)
    assert torch.equal(back[:, :1600], dense)
    assert (back[:, 1600] == 0).all()  # padding rows hold nothing
    nonzero = dense.abs().sum(-1) > 0
    covered = torch.zeros(b, 1601, dtype=torch.bool).scatter_(1, pixels, True)[:, :1600]
    assert nonzero.any() and not (nonzero & ~covered).any()
    for row in range(b):  # each pixel once, padding (1600) at the end
        real = pixels[row][pixels[row] < 1600]
        assert len(real.unique()) == len(real)
        assert (pixels[row][len(real) :] == 1600).all()


def test_render_jacobian_with_carried_state():
    brush = build_brush(DynamicBrushConfig())
    canvas = Canvas(size_mm=20.0, pixels=20)
    cfg = SplatConfig()
    nodes, batch = order_problems()
    state = brush.footprints(batch.dense(nodes))[1][:, -1].flip(0)  # another stroke's end
    _, jac = render_jacobian(nodes, batch, brush, canvas, init_state=state, splat=cfg)
    ref = reference_jacobian(nodes, batch, brush, canvas, cfg, init_state=state)
    torch.testing.assert_close(jac, ref, atol=1e-10, rtol=1e-8)


def test_render_jacobian_bad_nodes():
    nodes, batch = order_problems()
    with pytest.raises(TorchcalliError, match=r"\(B, 3, Nmax\+1\) = \(3, 3, 6\)"):
        render_jacobian(nodes[:, :, :5], batch)
    bad = nodes.clone()
    bad[1, 0, 0] = math.inf
    with pytest.raises(TorchcalliError, match="NaN or infinite"):
        render_jacobian(bad, batch)


@pytest.mark.parametrize("kind", ["dynamic", "simple"])
def test_tensor_and_list_inputs_agree(kind):
    canvas = Canvas(size_mm=60.0, pixels=48)
    strokes = [curve(20, x0=5.0 + 10 * s, y0=8.0 + 12 * s, z=3.0) for s in range(3)]
    stacked = simulate(torch.stack(strokes), BRUSHES[kind], canvas)
    assert stacked.shape == (3, 48, 48)
    assert 0.9 < stacked.amax() <= 1.0 and stacked.amin() >= 0
    torch.testing.assert_close(simulate(strokes, BRUSHES[kind], canvas), stacked, atol=0, rtol=0)
    # strokes of different lengths: each as if drawn alone
    ragged = [curve(m, x0=5.0 + 10 * s, y0=8.0 + 12 * s, z=3.0) for s, m in enumerate((9, 20, 14))]
    together = simulate(ragged, BRUSHES[kind], canvas)
    for s, stroke in enumerate(ragged):
        alone = simulate(stroke[None], BRUSHES[kind], canvas)
        torch.testing.assert_close(together[s : s + 1], alone, atol=1e-6, rtol=0)


def test_brush_forms_and_default():
    canvas = Canvas(size_mm=60.0, pixels=32)
    traj = torch.stack([curve(16, x0=10.0, y0=20.0, z=4.0)])
    dynamic = simulate(traj, canvas=canvas)
    torch.testing.assert_close(simulate(traj, DynamicBrushConfig(), canvas), dynamic)
    torch.testing.assert_close(simulate(traj, build_brush(DynamicBrushConfig()), canvas), dynamic)
    simple = simulate(traj, OmegaConf.create({"kind": "simple"}), canvas)
    torch.testing.assert_close(simulate(traj, {"kind": "simple"}, canvas), simple)
    assert (simple - dynamic).abs().max() > 0.1  # the two brushes differ
    with pytest.raises(TorchcalliError, match="unknown brush kind"):
        simulate(traj, {"kind": "sponge"}, canvas)


def test_simulate_is_differentiable():
    canvas = Canvas(size_mm=12.0, pixels=8)
    traj = curve(5, x0=2.0, y0=3.0, z=2.5)[None].clone()
    traj[..., 0] = 2 + 1.5 * torch.arange(5, dtype=F64)  # 1.5 mm steps: in the 12 mm box
    traj[..., 1] = 4 + 0.3 * torch.arange(5, dtype=F64) ** 2
    traj[..., 2] = 2.5
    for kind in ("simple", "dynamic"):
        brush = build_brush(BRUSHES[kind])
        x = traj.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(
            lambda p, brush=brush: simulate(p, brush, canvas), (x,), eps=1e-6, atol=1e-5
        )


@pytest.mark.parametrize(
    "trajectory, message",
    [
        (torch.zeros(2, 5), r"shape \(B, M, 3\)"),
        (torch.zeros(2, 5, 2), r"shape \(B, M, 3\)"),
        (torch.zeros(0, 5, 3), "at least one stroke"),
        (torch.zeros(2, 1, 3), "at least 2 samples"),
        (torch.zeros(1, 4, 3, dtype=torch.long), "float32 or float64"),
        (torch.zeros(1, 4, 3, dtype=torch.float16), "float32 or float64"),  # not half the ink
        (torch.tensor([[[0.0, 1.0, 1e6], [1.0, 1.0, 1.0]]]), r"z \(press depth"),
        (torch.tensor([[[0.0, 1.0, 3e38], [1.0, 1.0, 1.0]]]), r"z \(press depth"),
        (torch.tensor([[[-1e5, 1.0, 1.0], [1.0, 1.0, 1.0]]]), r"x, y must be within"),
        (torch.tensor([[[0.0, 1.0, math.nan], [1.0, 1.0, 1.0]]]), "NaN or infinite"),
        (torch.tensor([[[0.0, 1.0, math.inf], [1.0, 1.0, 1.0]]]), "NaN or infinite"),
        ([], "empty"),
        ([torch.zeros(4, 3), torch.zeros(4)], r"stroke 1 must have shape \(M, 3\)"),
        ([torch.zeros(4, 3), "abc"], "stroke 1 must be a"),
        ([torch.zeros(1, 3)], "stroke 0 needs at least 2 samples"),
        ([torch.tensor([[0.0, 0.0, 1.0], [math.nan, 0.0, 1.0]])], "stroke 0 contains NaN"),
        ("trajectory.json", "must be a"),
    ],
)
def test_bad_trajectories_are_user_errors(trajectory, message):
    with pytest.raises(TorchcalliError, match=message):
        simulate(trajectory)


def test_bad_init_state_and_canvas():
    traj = torch.stack([curve(8, x0=10.0, y0=10.0, z=2.0, dtype=torch.float32)])
    with pytest.raises(TorchcalliError, match="init_state"):
        simulate(traj, init_state=torch.zeros(2, 7))
    with pytest.raises(TorchcalliError, match="canvas"):
        simulate(traj, canvas=128)


# --------------------------------------------------------------------------- the script

SCRIPT = REPO / "scripts" / "simulate.py"


def strokes_json(tmp_path) -> list[torch.Tensor]:
    strokes = [curve(30, x0=20.0, y0=30.0, z=4.0), curve(18, x0=40.0, y0=70.0, z=3.0)]
    (tmp_path / "char.json").write_text(json.dumps({"strokes": [s.tolist() for s in strokes]}))
    return [s.float() for s in strokes]


def expected_png(strokes, brush=None, canvas=None) -> np.ndarray:
    ink = simulate(strokes, brush, canvas)
    return np.rint(255 * torch.prod(1 - ink, dim=0).numpy())


def read_png(path) -> np.ndarray:
    gray = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert gray is not None and gray.dtype == np.uint8
    return gray


def test_script_end_to_end(tmp_path):
    strokes = strokes_json(tmp_path)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def start(*args):
        return subprocess.Popen(
            [sys.executable, str(SCRIPT), *args],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    good = start("trajectory=char.json", "out=out/char.png")
    bad = start("trajectory=nowhere.json", "out=missing.png")
    _, err = good.communicate(timeout=180)
    assert good.returncode == 0, err
    gray = read_png(tmp_path / "out" / "char.png")
    assert gray.shape == Canvas().shape
    assert np.abs(gray.astype(float) - expected_png(strokes)).max() <= 1
    assert gray.max() == 255 and gray.min() < 30  # white paper, dark ink
    out, err = bad.communicate(timeout=180)
    assert bad.returncode == 2
    assert err.strip().splitlines() == [
        f"error: trajectory file not found: {tmp_path}/nowhere.json"
    ]
    assert "Traceback" not in out + err
    assert not (tmp_path / "missing.png").exists()


def run_in_process(tmp_path, monkeypatch, capsys, *args) -> tuple[int, str]:
    """Run scripts/simulate.py as __main__ in this process: (exit code, stderr)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *args])
    code = 0
    try:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("form", ["list", "tensor", "dict"])
def test_script_reads_torch_files(tmp_path, monkeypatch, capsys, form):
    strokes = strokes_json(tmp_path)
    if form == "tensor":
        strokes = [s[:18] for s in strokes]
        data = torch.stack(strokes)
    else:
        data = {"trajectory": strokes} if form == "dict" else strokes
    torch.save(data, tmp_path / "char.pt")
    args = ("trajectory=char.pt", "out=char.png", "brush=simple", "canvas.pixels=64")
    code, err = run_in_process(tmp_path, monkeypatch, capsys, *args)
    assert code == 0, err
    want = expected_png(strokes, SimpleBrushConfig(), Canvas(pixels=64))
    assert np.abs(read_png(tmp_path / "char.png").astype(float) - want).max() <= 1


def test_script_without_dipping_carries_the_state(tmp_path, monkeypatch, capsys):
    strokes = strokes_json(tmp_path)
    for s in strokes:  # pressed to the end: the brush leaves stroke 0 bent
        s[:, 2] = 4.0
    (tmp_path / "char.json").write_text(json.dumps({"strokes": [s.tolist() for s in strokes]}))
    code, err = run_in_process(tmp_path, monkeypatch, capsys, "trajectory=char.json", "out=a.png")
    assert code == 0, err
    code, err = run_in_process(
        tmp_path, monkeypatch, capsys, "trajectory=char.json", "out=b.png", "schedule.dip_every=0"
    )
    assert code == 0, err
    brush = build_brush(DynamicBrushConfig())
    first = strokes[0][None]
    state = brush.footprints(first)[1][:, -1]
    ink = torch.cat([simulate(first, brush), simulate(strokes[1][None], brush, init_state=state)])
    want = np.rint(255 * torch.prod(1 - ink, dim=0).numpy())
    carried = read_png(tmp_path / "b.png").astype(float)
    assert np.abs(carried - want).max() <= 1
    assert np.abs(carried - read_png(tmp_path / "a.png")).max() > 10


@pytest.mark.parametrize(
    "name, content, args, message",
    [
        ("broken.json", '{"strokes": [[[1, 2, 3]', [], "not valid JSON"),
        ("flat.json", '{"strokes": [[[1, 2], [3, 4]]]}', [], "list of [x, y, z] points"),
        ("list.json", "[[[1, 2, 3], [2, 3, 4]]]", [], '{"strokes":'),
        ("nan.json", '{"strokes": [[[1, 2, NaN], [3, 4, 1]]]}', [], "contains NaN"),
        ("one.json", '{"strokes": [[[1, 2, 3]]]}', [], "at least 2 samples"),
        ("char.txt", "1 2 3", [], "must end in .json or .pt"),
        ("char.pt", b"not a torch file", [], "not a readable torch file"),
        ("mixed.pt", "tensor-and-str", [], "stroke 2 must be an (M, 3) tensor, got str"),
        ("char.json", None, ["out=blocker/x.png"], "cannot write"),
        ("char.json", None, ["out=x.jpg"], "out must be a .png"),
        ("char.json", None, ["out=x.png", "splat.cutoff=0"], "splat.cutoff"),
        ("char.json", None, ["out=x.png", "canvas.pixels=0"], "canvas.pixels = 0 is out of range"),
    ],
)
def test_script_bad_inputs_exit_2(tmp_path, monkeypatch, capsys, name, content, args, message):
    strokes_json(tmp_path)
    (tmp_path / "blocker").write_text("a file, not a folder")
    if content == "tensor-and-str":
        torch.save([torch.zeros(10, 3), "x"], tmp_path / name)
    elif isinstance(content, bytes):
        (tmp_path / name).write_bytes(content)
    elif content is not None:
        (tmp_path / name).write_text(content)
    if not any(a.startswith("out=") for a in args):
        args = [*args, "out=x.png"]
    code, err = run_in_process(tmp_path, monkeypatch, capsys, f"trajectory={name}", *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert message in lines[0] and "weights_only" not in err
    assert not list(tmp_path.glob("**/*.png")) and not list(tmp_path.glob("**/*.jpg"))


def test_script_needs_trajectory_and_out(tmp_path, monkeypatch, capsys):
    strokes_json(tmp_path)
    code, err = run_in_process(tmp_path, monkeypatch, capsys, "trajectory=char.json")
    assert (
        code == 2
        and err.strip() == "error: out is missing: python scripts/simulate.py trajectory=X out=Y"
    )
