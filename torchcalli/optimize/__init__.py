"""Character optimisation: every stroke at every polynomial order in one LM batch.

The objective of one (stroke, order) problem is the paper's eq. (17)
(:mod:`~torchcalli.optimize.objective`); per stroke, the order with the smallest
final pixel error wins (paper, section V-E). One module a concept:

- :mod:`~torchcalli.optimize.configure`: :func:`setup`, a validated configuration
  and the brush, canvas and device it builds;
- :mod:`~torchcalli.optimize.problems`: the (stroke, order) problems and their bounds;
- :mod:`~torchcalli.optimize.objective`: their residual and Jacobian;
- :mod:`~torchcalli.optimize.progress`: log lines and TensorBoard cost curves;
- :mod:`~torchcalli.optimize.solve`: the solve of every character, the best order kept;
- :mod:`~torchcalli.optimize.result`: :class:`Result` and its file format;
- :mod:`~torchcalli.optimize.evaluate`: the strokes drawn again and scored;
- :mod:`~torchcalli.optimize.metrics`: :func:`iou` and :func:`composite`.
"""

from torchcalli.config import OptimizeConfig
from torchcalli.optimize.configure import Setup, setup
from torchcalli.optimize.evaluate import render_result
from torchcalli.optimize.metrics import composite, iou
from torchcalli.optimize.problems import ProblemSet, character_problems
from torchcalli.optimize.result import Result
from torchcalli.optimize.solve import (
    initial_result,
    optimize_character,
    optimize_characters,
    optimize_loaded,
)

__all__ = [
    "OptimizeConfig",
    "Result",
    "Setup",
    "setup",
    "ProblemSet",
    "character_problems",
    "optimize_character",
    "optimize_characters",
    "optimize_loaded",
    "initial_result",
    "render_result",
    "iou",
    "composite",
]
