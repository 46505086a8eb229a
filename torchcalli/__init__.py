"""torchcalli: robot Chinese calligraphy with a differentiable dynamic brush.

Implements Wang et al., "Robot Calligraphy using Pseudospectral Optimal Control
in Conjunction with a Novel Dynamic Brush Model" (IROS 2020) in PyTorch.

    import torchcalli as tc
    res = tc.optimize_character("思")    # Result of tensors
    ink = tc.simulate(res.trajectory)     # (S, H, W), differentiable
"""

from torchcalli import config
from torchcalli.brush import DynamicBrush, SimpleBrush, build_brush
from torchcalli.canvas import Canvas
from torchcalli.chars import Character, embedded_characters, load_character
from torchcalli.config import AppConfig
from torchcalli.errors import TorchcalliError
from torchcalli.lm import LMConfig, LMInfo
from torchcalli.lm import solve as lm_solve
from torchcalli.optimize import Result, optimize_character, optimize_characters
from torchcalli.simulate import simulate

__all__ = [
    "AppConfig",
    "Canvas",
    "Character",
    "DynamicBrush",
    "LMConfig",
    "LMInfo",
    "Result",
    "SimpleBrush",
    "TorchcalliError",
    "build_brush",
    "config",
    "embedded_characters",
    "lm_solve",
    "load_character",
    "optimize_character",
    "optimize_characters",
    "simulate",
]
__version__ = "0.1.0"
