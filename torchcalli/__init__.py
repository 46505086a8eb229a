"""torchcalli: robot Chinese calligraphy with a differentiable dynamic brush.

Implements Wang et al., "Robot Calligraphy using Pseudospectral Optimal Control
in Conjunction with a Novel Dynamic Brush Model" (IROS 2020) in PyTorch.

    import torchcalli as tc
    res = tc.optimize_character("思")    # Result of tensors
    ink = tc.simulate(res.trajectory)     # (S, H, W), differentiable
"""

import importlib

# `simulate` is both a submodule and its function: bind the function now, or the
# submodule's import would shadow it. (It does not import torchcalli.chars.)
from torchcalli.simulate import simulate as simulate

# Public names and the modules that define them. They load on first use, so that
# `python -m torchcalli.chars` runs its module once and light uses stay light.
_EXPORTS = {
    "AppConfig": "config",
    "Canvas": "canvas",
    "Character": "chars",
    "DynamicBrush": "brush",
    "LMConfig": "lm",
    "LMInfo": "lm",
    "Result": "optimize",
    "SimpleBrush": "brush",
    "TorchcalliError": "errors",
    "build_brush": "brush",
    "embedded_characters": "chars",
    "load_character": "chars",
    "lm_solve": "lm:solve",
    "optimize_character": "optimize",
    "optimize_characters": "optimize",
}

__all__ = sorted([*_EXPORTS, "simulate"])
__version__ = "0.1.0"


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'torchcalli' has no attribute {name!r}")
    module, _, attr = _EXPORTS[name].partition(":")
    value = getattr(importlib.import_module(f"torchcalli.{module}"), attr or name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
