"""The brush mark: the narrow waist between brush dynamics and pixels.

A brush turns a dense trajectory (B, M, 3) into one mark per sample; the
rasteriser turns marks into ink. Nothing else crosses between the two, so the
Jacobian of the pixels with respect to the trajectory factors through these few
numbers per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

#: The shapes a mark can take.
DISC = "disc"  # simple brush (Kwok et al.): a filled circle
TEARDROP = "teardrop"  # dynamic brush (paper Fig. 3): flat end at the root, parabola to a tip


@dataclass(frozen=True)
class Footprint:
    """One brush mark per trajectory sample, batch first.

    Attributes:
        shape: ``"disc"`` or ``"teardrop"``.
        root: (B, M, 2) mm, paper frame. Disc: its centre. Teardrop: the middle
            of the flat end (paper eq. (4)).
        direction: (B, M, 2) unit vector in the paper plane from the root
            towards the tip (ignored for a disc).
        width: (B, M) mm. Disc: its diameter. Teardrop: the width of the flat end.
            A width <= 0 paints nothing (the brush is lifted).
        length: (B, M) mm. Teardrop: distance from the root to the tip along
            ``direction`` (the drag d). Disc: unused (zeros).
    """

    shape: str
    root: Tensor
    direction: Tensor
    width: Tensor
    length: Tensor
