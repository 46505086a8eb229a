"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchcalli.config import register_configs

# conf/ refers to the dataclass schemas (e.g. brush/dynamic_schema) in ConfigStore
register_configs()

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
