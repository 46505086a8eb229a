"""``paper_bleed``: wet ink spreads into the paper.

Capillary wicking carries a share of the laid ink outward: the ink's optical
density (Beer-Lambert, as the rasteriser composes it: ink = 1 - exp(-D)) is
blurred by a Gaussian of sigma and strengthened by a gain, so the 0.5 contour
moves out and the edges soften. The model lays ink where the brush touches only.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from torchcalli.sim2real.catalog import Effect, Param, register

#: Largest kernel half-width, in sigmas.
TRUNCATE = 3.0


def gaussian_blur(image, sigma_px, max_sigma_px: float):
    """(B, H, W) blurred by a Gaussian of sigma_px (B,) pixels, separable, differentiable."""
    half = max(1, math.ceil(TRUNCATE * max_sigma_px))
    x = torch.arange(-half, half + 1, dtype=image.dtype, device=image.device)
    s = sigma_px.clamp_min(0.05)[:, None]
    k = torch.exp(-0.5 * (x[None] / s) ** 2)
    k = k / k.sum(1, keepdim=True)  # (B, K)
    b = image.shape[0]
    img = image[None]  # (1, B, H, W): one group per problem
    img = F.conv2d(F.pad(img, (half, half, 0, 0), mode="replicate"), k[:, None, None, :], groups=b)
    img = F.conv2d(F.pad(img, (0, 0, half, half), mode="replicate"), k[:, None, :, None], groups=b)
    return img[0]


@register
class PaperBleed(Effect):
    name = "paper_bleed"
    stage = "image"
    doc = "ink spreads into the paper: density blurred by sigma, times (1 + gain)"
    params = (
        Param("sigma_mm", 0.0, 0.3, 0.0, 2.0, 0.5, "mm"),
        Param("gain", 0.0, 0.0, -0.5, 3.0, 0.5, ""),
    )

    def image(self, ink, theta, mm_per_px):
        density = -torch.log1p(-ink.clamp(0.0, 1.0 - 1e-6))
        sigma_px = theta[:, 0] / mm_per_px
        spread = gaussian_blur(density, sigma_px, self.params[0].upper / mm_per_px)
        return -torch.expm1(-spread * (1.0 + theta[:, 1, None, None]))

    def compensate_reference(self, reference, values, mm_per_px):
        """Aim for the reference thinned so that the bleed grows it back: each stroke
        image is eroded by the distance its 0.5 contour moves under the bleed."""
        theta = values.to(reference)[None]
        band = torch.zeros(1, 64, 64, dtype=reference.dtype, device=reference.device)
        w = max(2, round(4.0 / mm_per_px))  # a 4 mm wide band, the typical stroke
        band[:, :, 32 - w // 2 : 32 - w // 2 + w] = 1.0
        grown = float((self.image(band, theta, mm_per_px)[0, 32] > 0.5).sum()) - w
        radius = max(0, round(grown / 2))
        if radius == 0:
            return reference
        size = 2 * radius + 1
        inv = 1.0 - reference[:, None]
        eroded = 1.0 - F.max_pool2d(inv, size, stride=1, padding=radius)
        return eroded[:, 0]
