"""Character optimisation: batch of all strokes x orders, order choice, Result, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import torchcalli as tc
from tests.conftest import host_reads
from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig, SimpleBrushConfig
from torchcalli.errors import TorchcalliError
from torchcalli.lm import LMConfig
from torchcalli.optimize import Result, composite, iou, optimize_character, optimize_characters
from torchcalli.optimize.objective import take_batch
from torchcalli.schedule import ScheduleConfig


def small(**opt) -> AppConfig:
    """A configuration small enough for the test suite: 64 px, orders 3-4, 20 samples
    optimised and drawn (as the defaults, the same count: the ink depends on it)."""
    base = dict(orders=[3, 4], samples=20, draw_samples=20)
    base.update(opt)
    return AppConfig(
        device="cpu",
        tensorboard=False,
        canvas=CanvasConfig(pixels=64, eval_pixels=96),
        optimize=OptimizeConfig(**base),
        solver=LMConfig(max_iters=8),
    )


def test_iou_and_composite():
    a = torch.zeros(2, 4, 4)
    a[0, :2] = 1.0
    a[1, :, :2] = 1.0
    assert iou(a[0], a[0]) == 1.0
    assert iou(a[0], a[1]) == pytest.approx(4 / 12)
    assert iou(torch.zeros(3, 3), torch.zeros(3, 3)) == 1.0
    c = composite(a)
    assert c.shape == (4, 4) and c.sum() == 12


@pytest.fixture(scope="module")
def er():
    return optimize_character("二", small())


def test_result_shapes_and_choice(er: Result):
    S, n1 = 2, 5
    assert er.char == "二"
    assert er.orders.shape == (S,) and set(er.orders.tolist()) <= {3, 4}
    assert er.nodes.shape == (S, 3, n1) and er.initial_nodes.shape == (S, 3, n1)
    assert er.trajectory.shape == (S, 20, 3) and er.times.shape == (S, 20)
    assert er.states.shape == (S, 20, 7)
    assert er.reference.shape == er.optimized.shape == (S, 64, 64)
    assert er.problem_stroke.tolist() == [0, 0, 1, 1] and er.problem_order.tolist() == [3, 4] * 2
    # the chosen order has the smallest final pixel error of its stroke
    for s, st in enumerate(er.metrics["strokes"]):
        by_order = {int(k): v for k, v in st["pixel_error_by_order"].items()}
        assert st["order"] == min(by_order, key=by_order.get) == int(er.orders[s])
    # padded node columns stay zero; z stays within the bounds
    for s, n in enumerate(er.orders.tolist()):
        assert torch.all(er.nodes[s, :, n + 1 :] == 0)
    assert float(er.nodes[:, 2].min()) >= 0 and float(er.nodes[:, 2].max()) <= 12.0
    # times start at 0 and grow at the writing speed
    assert torch.all(er.times[:, 0] == 0) and torch.all(er.times.diff(dim=1) >= 0)


def test_optimisation_improves_the_character(er: Result):
    m = er.metrics
    assert m["iou"]["optimized"] > m["iou"]["initial"]
    assert m["pixel_error"]["optimized"] < m["pixel_error"]["initial"]
    assert set(m["iou_512"]) == {"initial", "optimized"}
    costs = er.cost
    assert torch.all(costs[:, -1] <= costs[:, 0] + 1e-6)  # LM never accepts an uphill step
    assert m["problems"]["count"] == 4


def test_result_trajectory_is_what_simulate_takes(er: Result):
    ink = tc.simulate(er.trajectory, canvas=tc.Canvas(pixels=64))
    assert ink.shape == (2, 64, 64)
    # the exported dense trajectory paints what the optimiser saw, up to sampling
    assert float(iou(composite(ink), composite(er.optimized))) > 0.8


def test_result_save_load_roundtrip(er: Result, tmp_path):
    path = er.save(tmp_path / "r.pt")
    back = Result.load(path)
    assert back.char == er.char and torch.equal(back.nodes, er.nodes)
    assert back.metrics == er.metrics
    with pytest.raises(TorchcalliError, match="does not exist"):
        Result.load(tmp_path / "nope.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(TorchcalliError, match="not a readable torch file") as exc:
        Result.load(tmp_path / "junk.pt")
    # one line of our own: not torch's advice to load a user's file unsafely
    assert "\n" not in str(exc.value) and "weights_only" not in str(exc.value)
    torch.save({"x": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(TorchcalliError, match="not a torchcalli result"):
        Result.load(tmp_path / "other.pt")


def test_batch_of_characters_equals_single_runs():
    # float64: in float32 the batched matmuls round differently with the batch's
    # shape, and LM's accept/reject decisions amplify 1e-7 into millimetres.
    cfg = small(dtype="float64")
    singles = [optimize_character(c, cfg) for c in "一二"]
    both = optimize_characters(["一", "二"], cfg)
    assert [r.char for r in both] == ["一", "二"]
    for single, batched in zip(singles, both, strict=True):
        assert torch.equal(single.orders, batched.orders)
        torch.testing.assert_close(single.nodes, batched.nodes, atol=1e-3, rtol=1e-4)


def test_strokes_are_batched_by_width_where_padding_costs_more_than_a_batch():
    from torchcalli.canvas import Canvas
    from torchcalli.chars import load_character
    from torchcalli.optimize.problems import stroke_breaks
    from torchcalli.optimize.solve import BATCH_COLUMNS, width_groups
    from torchcalli.traj import ONE_PIECE, piece_columns

    opt = OptimizeConfig()
    canvas = Canvas(size_mm=120.0, pixels=128)

    def medians(chars):
        return [m for c in chars for m in load_character(c).medians_mm(canvas)]

    def width(median):
        cut = stroke_breaks(median, opt)
        orders = opt.orders if cut == ONE_PIECE else opt.piece_orders
        return max(piece_columns(n, cut) for n in orders), len(orders)

    many = medians("一三东中书乱二人写口国墨大天字学")
    groups = width_groups(many, opt)
    assert sorted(s for g in groups for s in g) == list(range(len(many)))
    assert len(groups) > 1
    for g in groups:  # within a batch, padding each narrower width costs < a batch
        top = max(width(many[s])[0] for s in g)
        for w in {width(many[s])[0] for s in g}:
            rows = sum(width(many[s])[1] for s in g if width(many[s])[0] == w)
            assert rows * (top - w) < BATCH_COLUMNS
    # the batches' padded columns: less than half of one batch padded to the widest
    cells = [(max(width(many[s])[0] for s in g), sum(width(many[s])[1] for s in g)) for g in groups]
    one = max(w for w, _ in cells) * sum(n for _, n in cells)
    assert sum(w * n for w, n in cells) < 0.5 * one
    # 思: two strokes in pieces among nine, not worth a batch of their own
    assert width_groups(medians("思"), opt) == [list(range(9))]


def test_batches_by_width_solve_what_one_padded_batch_solves(monkeypatch):
    # 写 has strokes in pieces: one batch padded to the widest against a batch a width
    # (every width its own batch: at this small size padding would cost less)
    from torchcalli.canvas import Canvas
    from torchcalli.chars import load_character
    from torchcalli.optimize import solve

    monkeypatch.setattr(solve, "BATCH_COLUMNS", 0)
    cfg = small(dtype="float64")
    medians = load_character("写").medians_mm(Canvas(size_mm=120.0, pixels=64))
    assert len(solve.width_groups(medians, cfg.optimize)) > 1
    grouped = optimize_character("写", cfg)
    cfg.optimize.batch_by_width = False
    padded = optimize_character("写", cfg)
    assert torch.equal(grouped.orders, padded.orders)
    torch.testing.assert_close(grouped.nodes, padded.nodes, atol=1e-3, rtol=1e-4)


def test_a_restart_raises_a_lower_order_to_the_same_trajectory():
    # order n holds every polynomial of a lower order: a problem stopped above a lower
    # order of its stroke restarts from that order's nodes, raised, drawing the same
    # samples (one-piece strokes and strokes in pieces alike); above none, no restart
    from torchcalli.optimize import setup
    from torchcalli.optimize.problems import build_problems, problem_set

    su = setup(small(orders=[3, 4, 5], samples=30, draw_samples=30))
    ch = tc.load_character("思")
    prob = build_problems(
        ch.medians_mm(su.canvas), ch.stroke_masks(su.canvas), range(len(ch)), su.opt, None, "cpu"
    )
    ps = problem_set(prob, su)
    assert len(set(prob.breaks)) > 1  # some strokes are in pieces
    gen = torch.Generator().manual_seed(0)
    x = ps.x0 + torch.randn(ps.x0.shape, generator=gen) * ps.active
    cost = {3: 1.0, 4: 2.0, 5: 5.0}
    cost = torch.tensor([cost[int(n)] for n in prob.order])
    top = (prob.order == 5).nonzero()[:, 0]
    rows, raised = ps.restart(x, cost, top)
    assert torch.equal(rows, top)
    n1 = x.shape[1] // 3
    low = torch.stack(
        [((prob.stroke == prob.stroke[b]) & (prob.order == 3)).nonzero()[0, 0] for b in top]
    )
    drawn = prob.batch.dense(x.reshape(-1, 3, n1))
    again = take_batch(prob.batch, top).dense(raised.reshape(-1, 3, n1))
    torch.testing.assert_close(again, drawn[low], atol=1e-3, rtol=0)
    # a problem already below every lower order of its stroke, and order 3, get none
    cost[top[0]] = 0.5
    rows, _ = ps.restart(x, cost, torch.cat([top[:1], low[:1]]))
    assert rows.numel() == 0
    off = setup(small(restart_from_lower=False))
    assert problem_set(prob, off).restart is None


def test_chosen_orders_below_the_padding():
    # every stroke may pick an order below the largest tried; nodes stay padded
    res = optimize_character("二", small(orders=[3, 8], samples=12, draw_samples=12))
    nodes = res.nodes.clone()
    orders = torch.tensor([3, 3])
    from torchcalli.optimize.evaluate import dense

    points = dense(nodes, orders, 12)
    assert points.shape == (2, 12, 3)
    assert res.nodes.shape == (2, 3, 9)


def test_no_dipping_carries_the_brush_state():
    cfg = small()
    cfg.schedule = ScheduleConfig(dip_every=0)
    res = optimize_character("二", cfg)
    assert res.metrics["schedule"]["dipped"] == [True, False]
    assert res.schedule.dipped == (True, False)
    # the second stroke starts from the first stroke's final brush state
    w0 = res.states[1, 0, 3]
    assert float(w0) > 0.0
    assert res.metrics["iou"]["optimized"] > res.metrics["iou"]["initial"]


def test_simple_brush():
    cfg = small()
    cfg.brush = SimpleBrushConfig()
    res = optimize_character("一", cfg)
    assert res.metrics["brush"] == "simple"
    assert res.metrics["iou"]["optimized"] > res.metrics["iou"]["initial"]


def test_non_converged_batch_is_reported_not_raised():
    cfg = small()
    cfg.solver = LMConfig(max_iters=1)
    res = optimize_character("一", cfg)
    assert res.metrics["problems"]["stop_reasons"] == {"max_iters": 2}
    assert all(st["stop"] == "max_iters" for st in res.metrics["strokes"])
    assert json.dumps(res.metrics)  # plain JSON


@pytest.mark.parametrize(
    "opt, match",
    [
        ({"orders": []}, r"optimize\.orders = \[\]: use a list of one or more"),
        ({"orders": [2, 3]}, "out of range"),
        ({"orders": [3, 9]}, "out of range"),
        ({"samples": 1}, r"optimize\.samples = 1 is out of range: use \[2, "),
        ({"draw_samples": 0}, r"optimize\.draw_samples = 0 is out of range: use \[2, "),
        ({"z_max": -1.0}, r"optimize\.z_max = -1\.0 is out of range: use \(0, "),
        ({"z0": 20.0}, r"optimize\.z0 = 20\.0 is out of range: use \[0, 12\] mm \(up to z_max\)"),
        ({"dtype": "float16"}, "optimize.dtype must be one of"),
        ({"refine_pixels": 32}, "finer than canvas.pixels = 64"),
        (
            {"refine_pixels": 2048},
            r"optimize\.refine_pixels = 2048 is out of range: use \[0, 1024\]",
        ),
        ({"refine_pixels": 1.5}, r"optimize\.refine_pixels = 1\.5: use an integer in \[0, 1024\]"),
        ({"piece_orders": []}, r"optimize\.piece_orders = \[\]: use a list of one or more"),
        (
            {"piece_orders": [2]},
            r"optimize\.piece_orders = \[2\] is out of range: use each value in \[3, 8\]",
        ),
        ({"split_angle": 0.0}, r"optimize\.split_angle = 0\.0 is out of range: use \(0, 180\]"),
        ({"split_angle": 200.0}, r"optimize\.split_angle = 200\.0 is out of range: use \(0, 180\]"),
        ({"init": "skeleton"}, "optimize.init must be one of"),
    ],
)
def test_bad_settings(opt, match):
    with pytest.raises(TorchcalliError, match=match):
        optimize_character("一", small(**opt))


def test_missing_device():
    cfg = small()
    cfg.device = "cuda:3"
    with pytest.raises(TorchcalliError, match="not available"):
        optimize_character("一", cfg)


def test_a_trial_step_far_off_the_page_is_a_cost_not_an_error():
    # an LM trial 30 m off the page (outside what render_points accepts from a user)
    # must come back as residuals the solver can reject, not fail the whole batch
    from torchcalli.optimize import character_problems, setup
    from torchcalli.simulate import render_points

    su = setup(small())
    ps = character_problems(tc.load_character("二"), su)
    index = torch.arange(len(ps.x0))
    far = ps.x0.clone().reshape(len(index), 3, -1)
    far[:, 0] += 30000.0
    far = far.reshape(len(index), -1)
    with pytest.raises(TorchcalliError, match="within"):
        render_points(torch.full((1, 4, 3), 30000.0))  # a user's points: refused
    r = ps.residual(far, index)
    r_j, jac = ps.jacobian(far, index)
    assert torch.isfinite(r).all() and torch.isfinite(jac).all()
    # the Jacobian's residuals are over the pixels the marks cover and one for the rest
    assert torch.allclose((r**2).sum(1), (r_j**2).sum(1))
    cost_far, cost_start = (r**2).sum(1), (ps.residual(ps.x0, index) ** 2).sum(1)
    assert (cost_far > cost_start).all()  # off the page paints nothing: the solver rejects it


def test_the_inner_loop_reads_only_window_sizes_from_the_device():
    # the value checks (NaN, Inf) of the brush and the rasteriser made each residual
    # call wait for the device five times, besides one read per window size; the
    # start is checked once, at the entry. Left: the windows' sizes (all groups at
    # once), and in a Jacobian the covered pixels and their largest count per problem
    from torchcalli.optimize import character_problems, setup
    from torchcalli.simulate import render_points

    for cfg, char in ((small(), "二"), (small(orders=[3, 4, 5, 6], samples=80), "思")):
        su = setup(cfg)
        ps = character_problems(tc.load_character(char), su)
        index = torch.arange(len(ps.x0))
        assert host_reads(ps.residual, ps.x0, index) == 1, char
        assert host_reads(ps.jacobian, ps.x0, index) == 3, char
    nan = torch.full((1, 4, 3), float("nan"))
    with pytest.raises(TorchcalliError, match="NaN"):
        render_points(nan)  # a user's points are still checked
    with pytest.raises(TorchcalliError, match="NaN"):
        su.brush.footprints(nan, None)  # and the brush's check is back on after the solver's


def test_nodes_stay_on_the_page():
    # x and y within the box and a tenth of its side around it, z from the paper to the
    # deepest press: a stroke the model cannot match is otherwise cheapest painted
    # nowhere, and an LM run on 乱 once sent one 0.8 m off the page, out of the arm's reach
    from torchcalli.optimize import character_problems, setup
    from torchcalli.optimize.problems import NODE_REACH_MM

    su = setup(small())
    ps = character_problems(tc.load_character("二"), su)
    size = su.canvas.size_mm
    lower = ps.lower.reshape(len(ps.x0), 3, -1)
    upper = ps.upper.reshape(len(ps.x0), 3, -1)
    x0 = ps.x0.reshape(len(ps.x0), 3, -1)
    reach = NODE_REACH_MM
    page_low = torch.full_like(lower[:, :2], -0.1 * size)
    page_high = torch.full_like(upper[:, :2], 1.1 * size)
    assert torch.equal(lower[:, :2], torch.maximum(x0[:, :2].float() - reach, page_low))
    assert torch.equal(upper[:, :2], torch.minimum(x0[:, :2].float() + reach, page_high))
    assert (lower[:, 2] == 0).all() and (upper[:, 2] == su.opt.z_max).all()
    assert ((x0 >= lower) & (x0 <= upper)).all()  # the medians' starts are on the page


def test_the_windowed_jacobian_is_the_full_canvas_one():
    """The objective's Jacobian on the pixels the marks cover (and one residual for the
    rest) gives the full canvas' J^T J, J^T r and cost, and the solver the same result."""
    from torchcalli import lm
    from torchcalli.optimize import setup
    from torchcalli.optimize.objective import take_batch
    from torchcalli.optimize.problems import build_problems, problem_set
    from torchcalli.simulate import render_jacobian

    su = setup(small(dtype="float64"))  # float64: both solves take the same steps
    ch = tc.load_character("永")
    prob = build_problems(
        ch.medians_mm(su.canvas),
        ch.stroke_masks(su.canvas),
        list(range(len(ch))),
        su.opt,
        None,
        su.device,
    )
    ps = problem_set(prob, su)
    n1 = ps.x0.shape[1] // 3

    def full_canvas(x, rows):
        nodes = x.reshape(len(rows), 3, n1)
        img, j_img = render_jacobian(
            nodes, take_batch(prob.batch, rows), su.brush, su.canvas, splat=su.splat
        )

        # the z terms and the x, y tethers: linear in x, their Jacobian by autograd
        def reg(v, row):
            return ps.residual(v[None], row)[0, -3 * n1 :]

        j_reg = torch.stack([torch.func.jacrev(reg)(v, rows[i : i + 1]) for i, v in enumerate(x)])
        return ps.residual(x, rows), torch.cat([j_img, j_reg], 1)

    index = torch.arange(len(ps.x0))
    x = ps.x0 + 0.3  # off the medians: the marks and the reference differ
    r_c, j_c = ps.jacobian(x, index)
    r_d, j_d = full_canvas(x, index)
    assert j_c.shape[1] < j_d.shape[1] / 4  # a small part of the canvas
    torch.testing.assert_close((r_c**2).sum(1), (r_d**2).sum(1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(j_c.mT @ j_c, j_d.mT @ j_d, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(j_c.mT @ r_c[..., None], j_d.mT @ r_d[..., None])
    bounds = dict(lower=ps.lower, upper=ps.upper, active=ps.active, cfg=lm.LMConfig(max_iters=8))
    _, windowed = lm.solve(ps.residual, ps.x0, jacobian=ps.jacobian, **bounds)
    _, full = lm.solve(ps.residual, ps.x0, jacobian=full_canvas, **bounds)
    assert (windowed.cost[:, -1] < windowed.cost[:, 0]).all()
    torch.testing.assert_close(windowed.cost, full.cost, rtol=1e-7, atol=1e-9)  # sums reordered


def test_coarse_to_fine_is_never_worse_at_512_px():
    """A second pass on a canvas twice as fine, from the first pass's solution, writes
    each character at least as close to its glyph at 512 px as one resolution does."""
    gains = []
    for char in "人口飞":
        one = small()
        one.canvas = CanvasConfig(pixels=64, eval_pixels=512)
        two = small(refine_pixels=128)
        two.canvas = CanvasConfig(pixels=64, eval_pixels=512)
        a, b = optimize_character(char, one), optimize_character(char, two)
        gains.append(b.metrics["iou_512"]["optimized"] - a.metrics["iou_512"]["optimized"])
        assert b.cost.shape[1] > a.cost.shape[1]  # the fine pass's history follows
    assert min(gains) >= 0, gains
    assert max(gains) > 0.005, gains


def test_a_hooked_stroke_in_pieces_matches_better_than_one_polynomial(tmp_path):
    # 飞's first stroke turns twice by more than 45 degrees: in pieces it follows the
    # hook that one polynomial of the same node budget cuts across
    base = dict(orders=[3, 4, 5], piece_orders=[3, 4], samples=40, draw_samples=40)
    solver = LMConfig(max_iters=15)
    runs = {}
    for angle in (45.0, 180.0):
        cfg = AppConfig(
            device="cpu",
            tensorboard=False,
            canvas=CanvasConfig(pixels=96, eval_pixels=256),
            optimize=OptimizeConfig(split_angle=angle, **base),
            solver=solver,
        )
        runs[angle] = optimize_character("飞", cfg)
    split, whole = runs[45.0], runs[180.0]
    assert [len(b) - 1 for b in split.stroke_breaks()][0] >= 2
    assert all(b == (0.0, 1.0) for b in whole.stroke_breaks())
    assert [st["pieces"] for st in split.metrics["strokes"]] == [
        len(b) - 1 for b in split.stroke_breaks()
    ]
    first = split.metrics["strokes"][0]
    assert first["iou_512"] > whole.metrics["strokes"][0]["iou_512"] + 0.02
    assert split.metrics["iou_512"]["optimized"] > whole.metrics["iou_512"]["optimized"]
    # the trajectory is the nodes in pieces (test_traj: a junction node is shared)
    from torchcalli.optimize.evaluate import dense

    points = dense(split.nodes, split.orders, 40, split.stroke_breaks())
    assert torch.equal(points, split.trajectory)
    # the file keeps the pieces; a result written before pieces reads as one polynomial
    back = Result.load(split.save(tmp_path / "r.pt"))
    assert back.breaks == split.breaks
    assert [n.shape[1] for n in back.node_list()] == [
        (len(b) - 1) * int(n) + 1 for n, b in zip(split.orders, split.stroke_breaks(), strict=True)
    ]
    old = {k: v for k, v in torch.load(tmp_path / "r.pt", weights_only=True).items()}
    del old["breaks"]
    torch.save(old, tmp_path / "old.pt")
    assert Result.load(tmp_path / "old.pt").stroke_breaks() == [(0.0, 1.0)] * len(split.orders)


def test_a_lifted_piece_stays_near_its_stroke():
    # 笔's sixth stroke ends in a 5 mm zigzag of its median; split there, the LM lifted
    # that piece off the paper and sent its nodes to the page's corners (-12, 132 mm),
    # where the arm's IK flips. Nodes stay within NODE_REACH_MM of where they started.
    from torchcalli.optimize.problems import NODE_REACH_MM

    cfg = small(orders=[4, 6], piece_orders=[5], samples=80, draw_samples=80)
    cfg.canvas = CanvasConfig()  # the settings of the validation run that met it
    cfg.solver = LMConfig(max_iters=20, cost_tol=1e-4, step_tol=1e-4)
    r = optimize_character("笔", cfg)
    moved = (r.nodes[:, :2] - r.initial_nodes[:, :2]).abs()
    assert float(moved.max()) <= NODE_REACH_MM + 1e-3
    assert float(r.trajectory[..., :2].min()) > 0.0
    assert float(r.trajectory[..., :2].max()) < 120.0


def test_nodes_keep_the_padded_width_when_every_stroke_is_in_pieces():
    # at 20 degrees every stroke of 水 is two pieces of order 3: 7 node columns each,
    # and the result still has Nmax + 1 = 9, as with one polynomial a stroke
    res = optimize_character("水", small(orders=[3, 8], piece_orders=[3], split_angle=20.0))
    assert [len(b) - 1 for b in res.stroke_breaks()] == [2, 2, 2, 2]
    assert res.nodes.shape == res.initial_nodes.shape == (4, 3, 9)
    assert not bool(res.nodes[..., 7:].any())
    assert [n.shape[1] for n in res.node_list()] == [7] * 4


def _initial_si_against_the_authors_figure(realdata, brush, **opt) -> float:
    """IoU at 512 px (ink > 0.5) of the initial 思 drawn with these settings against the
    authors' figure of their initial 思 (simu_init_dynamicBrush.png, 640 px)."""
    import cv2

    from torchcalli.chars import load_character
    from torchcalli.optimize import initial_result, render_result, setup

    figure = cv2.imread(str(realdata / "si_simulation" / "simu_init_dynamicBrush.png"), 0)
    ink = torch.from_numpy(1 - cv2.resize(figure, (512, 512), interpolation=cv2.INTER_AREA) / 255.0)
    app = AppConfig(brush=brush, tensorboard=False, optimize=OptimizeConfig(**opt))
    su = setup(app)
    character = load_character("思")
    drawn = render_result(initial_result(character, su), character, su)["initial"]
    return float(iou(drawn, ink.float()))


W20 = {"init": "w20", "orders": [5], "split_angle": 180.0}  # their ORDER = 6 CGL nodes


def _w20_brush():
    from omegaconf import OmegaConf

    from torchcalli.brush import DynamicBrushConfig

    yaml = OmegaConf.load(Path(__file__).resolve().parents[1] / "conf" / "brush" / "w20.yaml")
    return DynamicBrushConfig(**{k: v for k, v in yaml.items() if k != "defaults"})


def test_the_authors_initialisation_draws_their_figure_closer(realdata):
    """brush=w20 optimize.init=w20 (one order-5 polynomial a stroke, as their code) draws
    the initial 思 much closer to the authors' figure than the defaults: IoU 0.814
    against 0.407 measured."""
    from torchcalli.brush import DynamicBrushConfig

    default = _initial_si_against_the_authors_figure(realdata, DynamicBrushConfig())
    w20 = _initial_si_against_the_authors_figure(realdata, _w20_brush(), **W20)
    assert default < 0.45 and w20 > 0.80


@pytest.mark.xfail(
    strict=True,
    reason="0.814 measured: the splat renderer sums each mark's ink where the authors' "
    "code keeps the darkest of hard-edged marks, and rotated each mark about a point "
    "half a pixel from its anchor; their hook of 心 (stroke 7) also lies elsewhere",
)
def test_the_authors_figure_is_reproduced_at_512_px(realdata):
    """The bar: IoU >= 0.95 against the authors' figure of the initial 思."""
    w20 = _initial_si_against_the_authors_figure(realdata, _w20_brush(), **W20)
    assert w20 >= 0.95
