"""The one composite and the one ink-to-gray rule (torchcalli.imaging), on tensors and arrays."""

from __future__ import annotations

import ast

import numpy as np
import pytest
import torch

from tests.conftest import REPO
from torchcalli import imaging, pipeline
from torchcalli.imaging import composite, gray_to_ink, ink_to_gray, overlay
from torchcalli.optimize import composite as optimize_composite


def strokes() -> torch.Tensor:
    """(3, 5, 4) stroke ink in [0, 1], with values outside it to be clamped."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 5, 4, generator=g, dtype=torch.float64)
    x[0, 0, 0], x[1, 0, 1] = 1.4, -0.3
    return x


def test_composite_of_tensors_and_arrays_is_one_rule():
    x = strokes()
    # by hand: a pixel is bare only where every stroke leaves it bare
    bare = (1 - x[0].clamp(0, 1)) * (1 - x[1].clamp(0, 1)) * (1 - x[2].clamp(0, 1))
    torch.testing.assert_close(composite(x), 1 - bare)
    out = composite(x.numpy())
    assert isinstance(out, np.ndarray)
    np.testing.assert_allclose(out, (1 - bare).numpy(), rtol=0, atol=1e-15)
    torch.testing.assert_close(composite(x.transpose(0, 1), dim=1), 1 - bare)
    assert float(composite(x)[0, 0]) == 1.0  # a stroke's full ink covers the page


def test_composite_gradient():
    x = strokes().clamp(0.05, 0.95).requires_grad_()
    assert torch.autograd.gradcheck(composite, (x,))


def test_ink_to_gray_and_back():
    ink = torch.tensor([[0.0, 1.0], [0.5, 2.0]])
    gray = ink_to_gray(ink)
    assert gray.dtype == np.uint8 and gray.tolist() == [[255, 0], [128, 0]]
    assert np.array_equal(ink_to_gray(ink.numpy()), gray)
    assert np.array_equal(ink_to_gray(ink.double().numpy()), gray)
    x = strokes()[0].clamp(0, 1)
    assert np.abs(gray_to_ink(ink_to_gray(x)) - x.numpy()).max() <= 0.5 / 255 + 1e-12
    assert np.array_equal(gray_to_ink(torch.from_numpy(gray)), gray_to_ink(gray))


def test_overlay_of_tensors_and_arrays():
    ink = torch.tensor([[1.0, 1.0], [0.0, 0.0]])
    ref = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    out = overlay(ink, ref)
    assert out[0, 0].tolist() == [0, 0, 0] and out[0, 1].tolist() == [0, 170, 0]
    assert out[1, 0].tolist() == [0, 0, 220] and out[1, 1].tolist() == [255, 255, 255]
    assert np.array_equal(overlay(ink.numpy(), ref.numpy()), out)


def test_the_old_names_are_the_same_functions():
    assert optimize_composite is composite
    assert pipeline.ink_to_gray is ink_to_gray and pipeline.overlay is overlay


def _imports(path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_imaging_is_below_everything():
    assert _imports(REPO / "torchcalli" / "imaging.py") <= {"__future__", "numpy", "torch"}
    assert imaging.__all__ == ["composite", "gray_to_ink", "ink_to_gray", "overlay"]


@pytest.mark.parametrize("module", ["scan", "registration", "gap", "charts", "report"])
def test_the_diagnosis_takes_its_images_from_imaging(module):
    assert "torchcalli.pipeline" not in _imports(REPO / "torchcalli" / "sim2real" / f"{module}.py")
