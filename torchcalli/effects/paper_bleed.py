"""``paper_bleed``: wet ink spreads into the paper.

Capillary wicking carries a share of the laid ink outward: the ink's optical
density (Beer-Lambert, as the rasteriser composes it: ink = 1 - exp(-D)) is
blurred by a Gaussian of sigma and strengthened by a gain, so the 0.5 contour
moves out and the edges soften. The model lays ink where the brush touches only.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from torchcalli.effects import Effect, Param, catalogued

#: Largest kernel half-width, in sigmas.
TRUNCATE = 3.0
#: A contour move below this share of a pixel is not planned for.
MIN_MOVE_PX = 0.05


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


@catalogued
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
        image's 0.5 contour moved inward by as far as the bleed moves it outward, to
        1 / SUPERSAMPLE of a pixel."""
        radius_px = self._growth_px(values, mm_per_px)
        if abs(radius_px) < MIN_MOVE_PX:
            return reference
        return move_contours(reference, -radius_px)

    def plans(self, values, mm_per_px: float) -> bool:
        """When the bleed moves the contours by MIN_MOVE_PX of a pixel or more."""
        return abs(self._growth_px(values, mm_per_px)) >= MIN_MOVE_PX

    def _growth_px(self, values, mm_per_px: float) -> float:
        theta = torch.as_tensor(values, dtype=torch.float64)[None]
        return self.growth_mm(theta, mm_per_px) / mm_per_px

    def growth_mm(self, theta, mm_per_px: float) -> float:
        """How far the 0.5 contour of a 4 mm wide band (the typical stroke) moves out
        under the bleed, mm, on the raster the bleed works on (mm_per_px).

        The fit blurs that raster's samples, and how far a blur of given sigma moves
        the contour depends on the pixel (under a pixel, centre samples move little
        ink: 东, validation seed 10, fitted sigma 0.39 mm at 0.94 mm a pixel, grows
        the strokes 0.04 mm there and 0.47 mm on a raster 8 times finer), so it is
        measured there: the band's edges at PHASES sub-pixel offsets, each 0.5
        crossing interpolated between pixels, the interpolation's own bias taken
        off by measuring the band without the bleed the same way."""
        w = 4.0 / mm_per_px
        half = math.ceil(TRUNCATE * self.params[0].upper / mm_per_px + w)
        x = torch.arange(-half, half + 1, dtype=theta.dtype) - 0.5 / PHASES
        left = -w / 2 + torch.arange(PHASES, dtype=theta.dtype)[:, None] / PHASES
        cover = (torch.minimum(x + 0.5, left + w) - torch.maximum(x - 0.5, left)).clamp(0, 1)
        band = cover[:, None, :]  # (PHASES, 1, N): one problem a phase
        bled = self.image(band, theta.expand(PHASES, -1), mm_per_px)[:, 0]
        return float((_width(bled) - _width(cover)).mean()) / 2.0 * mm_per_px


def _width(rows):
    """(R, N) profiles -> (R,) width of their > 0.5 run, pixels, crossings interpolated."""
    out = []
    for p in rows.tolist():
        inside = [i for i, v in enumerate(p) if v > 0.5]
        if not inside:
            out.append(0.0)
            continue
        a, b = inside[0], inside[-1]
        lo = a - (p[a] - 0.5) / (p[a] - p[a - 1])
        hi = b + (p[b] - 0.5) / (p[b] - p[b + 1])
        out.append(hi - lo)
    return torch.tensor(out)


#: Sub-pixel offsets of the band's edges that :meth:`PaperBleed.growth_mm` averages.
PHASES = 8


#: How much finer than the canvas the moved contours are drawn.
SUPERSAMPLE = 8


def move_contours(images, distance_px: float):
    """(S, H, W) ink images with their 0.5 contours moved out by distance_px (in if
    negative), to 1 / SUPERSAMPLE of a pixel: through the signed distance to the
    contour on a finer raster, area-averaged back."""
    out = []
    for img in images.detach().cpu().double().numpy():
        h, w = img.shape
        fine = cv2.resize(img, (w * SUPERSAMPLE, h * SUPERSAMPLE), interpolation=cv2.INTER_LINEAR)
        inside = (fine > 0.5).astype(np.uint8)
        depth = cv2.distanceTransform(inside, cv2.DIST_L2, 5)  # fine px into the ink
        reach = cv2.distanceTransform(1 - inside, cv2.DIST_L2, 5)  # fine px outside it
        # the contour runs between the last fine pixel in and the first out
        signed = np.where(inside > 0, depth - 0.5, 0.5 - reach) + distance_px * SUPERSAMPLE
        moved = np.clip(signed + 0.5, 0.0, 1.0)
        out.append(cv2.resize(moved, (w, h), interpolation=cv2.INTER_AREA))
    return torch.from_numpy(np.stack(out)).to(images)
