"""The scores of the project: IoU of inked pixels, and strokes stacked into a character."""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.imaging import composite  # re-exported: torchcalli.optimize.composite

__all__ = ["composite", "iou"]


def iou(ink: Tensor, reference: Tensor) -> Tensor:
    """Intersection over union of ink > 0.5 against reference > 0.5.

    Args:
        ink, reference: (..., H, W) in [0, 1].
    Returns:
        (...) IoU; 1 where both are empty.
    """
    a, b = ink > 0.5, reference > 0.5
    inter = (a & b).sum((-2, -1)).float()
    union = (a | b).sum((-2, -1)).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
