"""Shared test fixtures."""

from __future__ import annotations

import atexit
import math
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

# The suite never reads or writes the user's cache (a fetched database there would
# change which characters exist): every test and every script it runs sees an empty
# cache of its own. Set before torchcalli is imported.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="torchcalli-tests-cache-")
atexit.register(shutil.rmtree, os.environ["XDG_CACHE_HOME"], ignore_errors=True)
# Ray keeps its token in ~/.ray unless given one: the tests' local Rays use their own
_RAY_TOKEN = Path(os.environ["XDG_CACHE_HOME"]) / "ray_auth_token"
_RAY_TOKEN.write_text(secrets.token_hex(32))
os.environ["RAY_AUTH_TOKEN_PATH"] = str(_RAY_TOKEN)

from torchcalli.jobs import store_configs  # noqa: E402

# conf/ refers to the dataclass schemas (e.g. brush/dynamic_schema) in ConfigStore
store_configs()

#: The authors' measurements and scans, beside the checkout (never copied into it).
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "wang2020"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def realdata() -> Path:
    """Path of shared/realdata/wang2020; skips the test where it is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real data not found at {REALDATA}")
    return REALDATA


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


class _HostReads(TorchDispatchMode):
    """Counts the ops that hand tensor values to Python: .item(), bool(), int() and
    float() (``_local_scalar_dense``), nonzero and boolean-mask indexing, whose output
    size is the data's. Each is a wait for the device on a GPU."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.__name__.split(".")[0]
        if name in ("_local_scalar_dense", "nonzero", "masked_select") or (
            name in ("index", "index_put", "index_put_")
            and any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in args[1] or ())
        ):
            self.count += 1
        return func(*args, **(kwargs or {}))


class _ListReads(TorchFunctionMode):
    """Counts .tolist() and .numpy(), which read values without an op of their own."""

    def __init__(self, reads: _HostReads):
        super().__init__()
        self.reads = reads

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if getattr(func, "__name__", "") in ("tolist", "numpy"):
            self.reads.count += 1
        return func(*args, **(kwargs or {}))


def host_reads(fn, *args) -> int:
    """How many times ``fn(*args)`` reads tensor values into Python (:class:`_HostReads`)."""
    reads = _HostReads()
    with _ListReads(reads), reads:
        fn(*args)
    return reads.count


def synthetic_strokes(samples: int = 40) -> list[torch.Tensor]:
    """A line, an arc and a hook in paper mm, pressed 2-4 mm: (M_s, 3) each."""
    t = torch.linspace(0, 1, samples, dtype=torch.float64)
    line = torch.stack((20 + 80 * t, 25 + 0 * t, 2 + 0 * t), dim=1)
    arc = torch.stack(
        (60 + 30 * torch.cos(math.pi * t), 60 + 30 * torch.sin(math.pi * t), 3 + t), 1
    )
    down = torch.stack((95 + 0 * t, 20 + 80 * t, 2 + 2 * t), dim=1)
    flick = torch.stack((95 - 15 * t, 100 - 8 * t, 4 - 3 * t), dim=1)
    return [line, arc, torch.cat((down, flick[1:]))]


def twin(**effects):
    """A twin world with the named effects on: ``twin(ink={"capacity_mm2": 250.0})``."""
    from torchcalli.twin import TwinConfig

    world = TwinConfig(name="test")
    for name, settings in effects.items():
        effect = getattr(world, name)
        effect.enabled = True
        for key, value in settings.items():
            setattr(effect, key, value)
    return world


def unsolved_run(out: Path, char: str, eval_pixels: int, *overrides: str) -> Path:
    """A run directory of scripts/optimize.py for ``char`` without the solve, in ``out``
    (``overrides``: more ``key=value`` settings)."""

    done = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "optimize.py"),
            f"char={char}",
            "optimize.enabled=false",
            f"canvas.eval_pixels={eval_pixels}",
            "tensorboard=false",
            f"hydra.run.dir={out}",
            *overrides,
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    assert done.returncode == 0, done.stderr
    return out
