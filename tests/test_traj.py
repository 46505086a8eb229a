"""CGL nodes, barycentric interpolation, order batches and initial nodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from numpy.polynomial import chebyshev

from torchcalli.errors import TorchcalliError
from torchcalli.traj import (
    MAX_ORDER,
    MIN_ORDER,
    ONE_PIECE,
    OrderBatch,
    barycentric_weights,
    cgl_nodes,
    corner_breaks,
    interpolation_matrix,
    nodes_from_median,
    piece_columns,
    piece_matrix,
    sample_taus,
)


def test_cgl_nodes_golden():
    # paper eq. (12), worked by hand
    assert torch.equal(cgl_nodes(2), torch.tensor([1.0, 0.0, -1.0], dtype=torch.float64))
    h = math.sqrt(0.5)
    expected = torch.tensor([1.0, h, 0.0, -h, -1.0], dtype=torch.float64)
    assert torch.allclose(cgl_nodes(4), expected, atol=1e-15, rtol=0)
    expected3 = torch.tensor([1.0, 0.5, -0.5, -1.0], dtype=torch.float64)
    assert torch.allclose(cgl_nodes(3), expected3, atol=1e-15, rtol=0)
    for n in range(1, 12):
        t = cgl_nodes(n)
        k = np.arange(n + 1)
        assert np.allclose(t.numpy(), np.cos(np.pi * k / n), atol=1e-15, rtol=0)
        assert torch.equal(t, -t.flip(0))  # exactly antisymmetric
    assert cgl_nodes(5, dtype=torch.float32).dtype == torch.float32


def test_barycentric_weights_golden():
    # paper eq. (14)
    assert barycentric_weights(1).tolist() == [0.5, -0.5]
    assert barycentric_weights(4).tolist() == [0.5, -1.0, 1.0, -1.0, 0.5]
    assert barycentric_weights(5).tolist() == [0.5, -1.0, 1.0, -1.0, 1.0, -0.5]


def test_sample_times():
    tau = sample_taus(5)
    assert tau.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    with pytest.raises(TorchcalliError, match="m must be >= 2"):
        sample_taus(1)


@pytest.mark.parametrize("n", range(MIN_ORDER, MAX_ORDER + 1))
@pytest.mark.parametrize("m", [7, 50])
def test_interpolation_matches_numpy_chebyshev(n, m):
    rng = np.random.default_rng(n * 100 + m)
    values = rng.normal(size=n + 1)
    t_nodes = cgl_nodes(n).numpy()
    t = 1.0 - 2.0 * sample_taus(m).numpy()
    coeffs = chebyshev.chebfit(t_nodes, values, n)  # degree-N interpolant of the node values
    expected = chebyshev.chebval(t, coeffs)
    mat = interpolation_matrix(n, m)
    assert mat.shape == (m, n + 1)
    assert np.allclose(mat.numpy() @ values, expected, atol=1e-11, rtol=0)
    assert torch.allclose(mat.sum(1), torch.ones(m, dtype=torch.float64), atol=1e-13, rtol=0)


@pytest.mark.parametrize("n", range(1, MAX_ORDER + 1))
def test_interpolation_exact_at_nodes(n):
    # samples that fall on nodes get one-hot rows: t = 1, t = -1, and t = 0 for even orders
    m = 2 * n + 1
    mat = interpolation_matrix(n, m)
    assert torch.isfinite(mat).all()
    assert torch.equal(mat[0], torch.eye(n + 1, dtype=torch.float64)[0])  # stroke start = node 0
    assert torch.equal(mat[-1], torch.eye(n + 1, dtype=torch.float64)[n])  # stroke end = node N
    if n % 2 == 0:
        assert torch.equal(mat[m // 2], torch.eye(n + 1, dtype=torch.float64)[n // 2])
    # sampled exactly at the nodes themselves, the interpolant returns the node values
    values = torch.randn(n + 1, dtype=torch.float64)
    t_nodes = cgl_nodes(n)
    t = 1.0 - 2.0 * sample_taus(m)
    for k in range(n + 1):
        hits = torch.nonzero(t == t_nodes[k]).flatten()
        for j in hits.tolist():
            assert (mat[j] @ values).item() == values[k].item()


def test_order_batch_mixed_orders_equal_per_order():
    orders = [3, 8, 5, 4, 6, 7, 3]
    m = 50
    batch = OrderBatch.build(orders, m, dtype=torch.float64)
    assert batch.n_max == 8 and batch.num_samples == m
    assert batch.orders.dtype == torch.long and batch.orders.tolist() == orders
    assert batch.mask.shape == (7, 9) and batch.matrix.shape == (7, m, 9)
    assert batch.mask.sum(1).tolist() == [n + 1 for n in orders]
    nodes = torch.randn(len(orders), 3, 9, dtype=torch.float64)
    # garbage in padded nodes must not reach the samples
    nodes = torch.where(batch.mask[:, None, :], nodes, torch.full_like(nodes, 1e6))
    dense = batch.dense(nodes)
    assert dense.shape == (7, m, 3)
    for b, n in enumerate(orders):
        single = interpolation_matrix(n, m) @ nodes[b, :, : n + 1].T  # (M, 3)
        assert torch.allclose(dense[b], single, atol=1e-12, rtol=0)
        assert not batch.matrix[b, :, n + 1 :].any()


def test_order_batch_float32_default_and_errors():
    batch = OrderBatch.build([3, 4], 10)
    assert batch.matrix.dtype == torch.float32
    with pytest.raises(TorchcalliError, match="orders must be whole numbers in 3..8"):
        OrderBatch.build([2, 4], 10)
    with pytest.raises(TorchcalliError, match="orders must be whole numbers in 3..8"):
        OrderBatch.build([9], 10)
    with pytest.raises(TorchcalliError, match="at least one order"):
        OrderBatch.build([], 10)
    with pytest.raises(TorchcalliError, match=r"nodes must have shape \(B, 3, Nmax\+1\)"):
        batch.dense(torch.zeros(2, 3, 4))


def _arc_position(poly: np.ndarray, point: np.ndarray) -> float:
    """Arc length along ``poly`` (P, 2) of the closest point to ``point``."""
    cum = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))))
    best, pos = np.inf, 0.0
    for i in range(len(poly) - 1):
        a, b = poly[i], poly[i + 1]
        seg = b - a
        length = np.linalg.norm(seg)
        if length == 0:
            continue
        s = np.clip(np.dot(point - a, seg) / length**2, 0.0, 1.0)
        d = np.linalg.norm(a + s * seg - point)
        if d < best:
            best, pos = d, cum[i] + s * length
    assert best < 1e-9
    return pos


@pytest.mark.parametrize("n", [3, 6, 8])
def test_nodes_from_median(n):
    median = torch.tensor(
        [[10.0, 20.0], [40.0, 20.0], [40.0, 20.0], [40.0, 60.0], [70.0, 100.0]],
        dtype=torch.float64,
    )
    nodes = nodes_from_median(median, n, 2.25)
    assert nodes.shape == (3, n + 1) and nodes.dtype == torch.float64
    assert torch.equal(nodes[:2, 0], median[0])  # node 0 = stroke start
    assert torch.allclose(nodes[:2, -1], median[-1], atol=1e-12, rtol=0)
    assert torch.equal(nodes[2], torch.full((n + 1,), 2.25, dtype=torch.float64))
    total = 30.0 + 40.0 + 50.0
    tau = (1.0 - np.cos(np.pi * np.arange(n + 1) / n)) / 2.0
    poly = median.numpy()
    for k in range(n + 1):
        s = _arc_position(poly, nodes[:2, k].numpy())
        assert s == pytest.approx(total * tau[k], abs=1e-9)


def test_nodes_from_median_at_equal_time_per_segment():
    """spacing="segment" (the authors' code): each median segment takes an equal share
    of time whatever its length; "arc" spaces the nodes by arc length."""
    median = torch.tensor([[0.0, 0.0], [1.0, 0.0], [11.0, 0.0]], dtype=torch.float64)
    by_segment = nodes_from_median(median, 2, 5.625, spacing="segment")
    by_arc = nodes_from_median(median, 2, 5.625)
    # order 2: nodes at tau = 0, 1/2, 1; tau = 1/2 ends the first of two segments
    assert torch.allclose(by_segment[:2].T, median, atol=1e-12, rtol=0)
    assert by_arc[0, 1] == pytest.approx(5.5, abs=1e-12)
    assert torch.equal(by_segment[2], torch.full((3,), 5.625, dtype=torch.float64))
    with pytest.raises(TorchcalliError, match="node spacing must be one of"):
        nodes_from_median(median, 2, 5.625, spacing="time")


def test_nodes_from_median_errors():
    with pytest.raises(TorchcalliError, match=r"\(P, 2\)"):
        nodes_from_median(torch.zeros(4, 3), 4, 2.25)
    with pytest.raises(TorchcalliError, match="at least 2 points"):
        nodes_from_median(torch.zeros(1, 2), 4, 2.25)
    bad = torch.tensor([[0.0, 0.0], [float("nan"), 1.0]])
    with pytest.raises(TorchcalliError, match="NaN"):
        nodes_from_median(bad, 4, 2.25)
    with pytest.raises(TorchcalliError, match="order n must be >= 1"):
        nodes_from_median(torch.zeros(3, 2), 0, 2.25)


def test_corner_breaks_split_where_the_median_turns():
    # an L: 30 mm right, then 20 mm down (a 90 degree corner), then 10 mm on down
    median = torch.tensor([[0.0, 0.0], [30.0, 0.0], [30.0, 20.0], [30.0, 30.0]])
    assert corner_breaks(median, 45.0) == pytest.approx((0.0, 0.5, 1.0))
    assert corner_breaks(median, 100.0) == ONE_PIECE  # the corner turns by only 90
    assert corner_breaks(median, 180.0) == ONE_PIECE
    repeated = torch.tensor([[0.0, 0.0], [30.0, 0.0], [30.0, 0.0], [30.0, 30.0]])
    assert corner_breaks(repeated, 45.0) == pytest.approx((0.0, 0.5, 1.0))
    assert corner_breaks(torch.tensor([[0.0, 0.0], [1.0, 1.0]]), 45.0) == ONE_PIECE


@pytest.mark.parametrize("n", [3, 5])
def test_pieces_follow_a_corner_with_a_node_on_it(n):
    median = torch.tensor([[0.0, 0.0], [30.0, 0.0], [30.0, 30.0]], dtype=torch.float64)
    cut = corner_breaks(median, 45.0)
    nodes = nodes_from_median(median, n, 2.0, cut)
    assert nodes.shape == (3, piece_columns(n, cut)) == (3, 2 * n + 1)
    assert torch.allclose(nodes[:2, n], torch.tensor([30.0, 0.0], dtype=torch.float64))
    m = 101
    mat = piece_matrix(n, m, cut)
    assert torch.allclose(mat.sum(1), torch.ones(m, dtype=torch.float64))
    path = mat @ nodes.T  # (M, 3)
    # each piece is a straight run of the median: the interpolant is exact on it
    first, second = path[:, 1].abs() < 1e-9, (path[:, 0] - 30.0).abs() < 1e-9
    assert bool((first | second).all())
    assert torch.allclose(path[0, :2], median[0]) and torch.allclose(path[-1, :2], median[-1])
    # sample 50 is at tau = 0.5, the break: the corner itself, one-hot on the shared node
    assert torch.allclose(path[50, :2], median[1])
    assert mat[50].tolist() == torch.eye(2 * n + 1, dtype=torch.float64)[n].tolist()
    # one piece is the plain interpolation matrix
    assert torch.equal(piece_matrix(n, m, ONE_PIECE), interpolation_matrix(n, m))


def test_order_batch_with_pieces_pads_to_the_widest():
    cut = (0.0, 0.25, 1.0)
    batch = OrderBatch.build([8, 5], 40, breaks=[ONE_PIECE, cut], dtype=torch.float64)
    assert batch.matrix.shape == (2, 40, 11) and batch.n_max == 10
    assert batch.mask.sum(1).tolist() == [9, 11]
    assert torch.equal(batch.matrix[1], piece_matrix(5, 40, cut))
    assert torch.equal(batch.matrix[0, :, :9], interpolation_matrix(8, 40))
    assert not bool(batch.matrix[0, :, 9:].any())
    for bad in [(0.0, 0.5), (0.0, 0.6, 0.6, 1.0), (0.1, 1.0)]:
        with pytest.raises(TorchcalliError, match="breaks must rise"):
            OrderBatch.build([5], 40, breaks=[bad])


def test_corner_breaks_leave_out_pieces_too_short_to_sample():
    # two vertices of one turn 1 mm apart, and a 1 mm hook at the end
    median = torch.tensor([[0.0, 0.0], [40.0, 0.0], [40.5, 0.5], [40.5, 40.0], [41.5, 40.0]])
    length = 40.0 + 0.5**0.5 + 39.5 + 1.0
    assert len(corner_breaks(median, 30.0)) == 5
    cut = corner_breaks(median, 30.0, min_share=0.05)
    assert cut == pytest.approx((0.0, 40.0 / length, 1.0))
    # the median's last millimetres zigzag: no piece shorter than min_mm
    jitter = torch.tensor([[0.0, 0.0], [40.0, 0.0], [41.0, 1.0], [42.0, 0.0], [43.0, 1.0]])
    assert len(corner_breaks(jitter, 30.0)) > 2
    assert corner_breaks(jitter, 30.0, min_mm=5.0) == ONE_PIECE
