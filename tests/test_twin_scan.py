"""The twin's scan effect: misregistration, optics blur, tone, sensor noise, JPEG."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from torchcalli.errors import TorchcalliError
from torchcalli.pipeline import ink_to_gray
from torchcalli.twin.scan import ScanConfig, apply, page_matrix, warp_page

SIZE_MM = 48.0
P = 192  # 0.25 mm/px
MPP = SIZE_MM / P


def neutral(**kw) -> ScanConfig:
    """Enabled, everything off but what ``kw`` sets."""
    base = dict(
        enabled=True,
        blur_mm=0.0,
        noise=0.0,
        gamma=1.0,
        shift_mm=[0.0, 0.0],
        rotation_deg=0.0,
        scale=1.0,
        paper_white=255.0,
        ink_black=0.0,
        jpeg_quality=0,
    )
    base.update(kw)
    return ScanConfig(**base)


def ellipse(center_mm=(20.0, 26.0), axes_mm=(9.0, 3.0), angle_deg=20.0) -> np.ndarray:
    """An anti-aliased ellipse of ink, (P, P), elongated so its orientation is sharp."""
    img = np.zeros((P * 8, P * 8), np.uint8)
    c = tuple(round(v / MPP * 8) for v in center_mm)
    ax = tuple(round(v / MPP * 8) for v in axes_mm)
    cv2.ellipse(img, c, ax, angle_deg, 0, 360, 255, -1)
    return cv2.resize(img.astype(np.float64) / 255, (P, P), interpolation=cv2.INTER_AREA)


def moments_mm(gray: np.ndarray):
    """Centroid (x, y) mm, orientation (deg, image axes, y down) and RMS radius (mm)
    of the darkness of a scan."""
    d = 255.0 - gray.astype(np.float64)
    v, u = np.mgrid[0:P, 0:P]
    x, y = (u + 0.5) * MPP, (v + 0.5) * MPP
    m = d.sum()
    cx, cy = (d * x).sum() / m, (d * y).sum() / m
    mu20 = (d * (x - cx) ** 2).sum() / m
    mu02 = (d * (y - cy) ** 2).sum() / m
    mu11 = (d * (x - cx) * (y - cy)).sum() / m
    phi = 0.5 * math.degrees(math.atan2(2 * mu11, mu20 - mu02))
    return np.array([cx, cy]), phi, math.sqrt(mu20 + mu02)


def test_disabled_is_ink_to_gray():
    ink = np.random.default_rng(0).uniform(-0.1, 1.1, (P, P))
    gray, truth = apply(ink, SIZE_MM, ScanConfig(), np.random.default_rng(0))
    assert gray.dtype == np.uint8 and gray.shape == (P, P)
    np.testing.assert_array_equal(gray, ink_to_gray(torch.from_numpy(ink)))
    assert truth["shift_mm"] == [0.0, 0.0]
    assert truth["rotation_deg"] == 0.0 and truth["scale"] == 1.0
    # the neutral enabled scanner is the same rule
    same, _ = apply(ink, SIZE_MM, neutral(), np.random.default_rng(0))
    np.testing.assert_array_equal(same, gray)


def test_defaults_are_a_slight_misregistration():
    cfg = ScanConfig()
    assert 0.5 < math.hypot(*cfg.shift_mm) < 2.0
    assert 0.3 < abs(cfg.rotation_deg) < 2.0
    assert 0 < cfg.blur_mm < 0.5 and 1 <= cfg.noise <= 4
    gray, truth = apply(
        ellipse(), SIZE_MM, dataclasses.replace(cfg, enabled=True), np.random.default_rng(0)
    )
    assert truth["shift_mm"] == cfg.shift_mm and truth["rotation_deg"] == cfg.rotation_deg
    assert truth["scale"] == cfg.scale and truth["noise"] == cfg.noise


@pytest.mark.parametrize("shift", [(1.3, -0.7), (-2.25, 0.4)])
def test_shift_moves_the_page(shift):
    ink = ellipse()
    ref, _ = apply(ink, SIZE_MM, neutral(), None)
    moved, truth = apply(ink, SIZE_MM, neutral(shift_mm=list(shift)), None)
    assert truth["shift_mm"] == list(shift)
    c0, _, _ = moments_mm(ref)
    c1, _, _ = moments_mm(moved)
    np.testing.assert_allclose(c1 - c0, shift, atol=0.1)
    # phase correlation agrees (cv2 returns the shift of its second image)
    (dx, dy), _ = cv2.phaseCorrelate(ref.astype(np.float64), moved.astype(np.float64))
    np.testing.assert_allclose(np.array([dx, dy]) * MPP, shift, atol=0.1)


def test_rotation_is_counter_clockwise_on_the_image():
    # a dot right of the centre, turned +90 degrees, comes up above it
    ink = np.zeros((P, P))
    ink[P // 2 - 2 : P // 2 + 2, P // 2 + 40 : P // 2 + 44] = 1.0
    gray, _ = apply(ink, SIZE_MM, neutral(rotation_deg=90.0), None)
    (cx, cy), _, _ = moments_mm(gray)
    assert cx == pytest.approx(SIZE_MM / 2, abs=0.1)
    assert cy == pytest.approx(SIZE_MM / 2 - 42 * MPP, abs=0.1)


@pytest.mark.parametrize("rot", [1.0, -0.6, 3.0])
def test_rotation_turns_the_page_by_the_set_angle(rot):
    ink = ellipse()
    ref, _ = apply(ink, SIZE_MM, neutral(), None)
    turned, _ = apply(ink, SIZE_MM, neutral(rotation_deg=rot), None)
    _, phi0, _ = moments_mm(ref)
    _, phi1, _ = moments_mm(turned)
    # image axes have y down: a counter-clockwise turn lowers the moment angle
    assert phi0 - phi1 == pytest.approx(rot, abs=0.1)


def test_full_misregistration_moves_the_centroid_as_documented():
    ink = ellipse()
    shift, rot, scale = [0.8, -1.1], 1.5, 1.03
    ref, _ = apply(ink, SIZE_MM, neutral(), None)
    moved, _ = apply(ink, SIZE_MM, neutral(shift_mm=shift, rotation_deg=rot, scale=scale), None)
    p, phi0, r0 = moments_mm(ref)
    q, phi1, r1 = moments_mm(moved)
    a = math.radians(rot)
    R = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    c = np.full(2, SIZE_MM / 2)
    np.testing.assert_allclose(q, c + scale * R @ (p - c) + shift, atol=0.1)
    assert phi0 - phi1 == pytest.approx(rot, abs=0.1)
    assert r1 / r0 == pytest.approx(scale, abs=0.003)


def test_warp_page_inverse_undoes_it():
    ink = cv2.GaussianBlur(ellipse(), (0, 0), 1.5)  # smooth: resampling is then near exact
    args = (SIZE_MM, [1.2, -0.9], 1.7, 1.02)
    there = warp_page(ink, *args, fill=0.0)
    back = warp_page(there, *args, fill=0.0, inverse=True)
    assert np.abs(back - ink).max() < 0.05  # two bilinear resamplings
    assert np.abs(back - ink).mean() < 1e-3
    assert abs(back.sum() - ink.sum()) < 1e-3 * ink.sum()
    # the forward matrix composed with cv2's inverse is the identity
    m = np.vstack([page_matrix(P, *args), [0, 0, 1]])
    inv = np.vstack([cv2.invertAffineTransform(m[:2]), [0, 0, 1]])
    np.testing.assert_allclose(m @ inv, np.eye(3), atol=1e-12)
    # the scan's own transform, undone, puts the character back
    gray, truth = apply(
        ink, SIZE_MM, neutral(shift_mm=[1.2, -0.9], rotation_deg=1.7, scale=1.02), None
    )
    undone = warp_page(
        gray, SIZE_MM, truth["shift_mm"], truth["rotation_deg"], truth["scale"], 255, inverse=True
    )
    c0, phi0, _ = moments_mm(ink_to_gray(torch.from_numpy(ink)))
    c1, phi1, _ = moments_mm(undone)
    np.testing.assert_allclose(c1, c0, atol=0.05)
    assert phi1 == pytest.approx(phi0, abs=0.05)


def test_uncovered_border_is_paper_white():
    ink = np.ones((P, P))  # a page inked all over
    gray, _ = apply(ink, SIZE_MM, neutral(rotation_deg=30.0, paper_white=240.0), None)
    assert gray[0, 0] == 240 and gray[-1, -1] == 240  # corners: no page there
    assert gray[P // 2, P // 2] == 0
    warped = warp_page(np.zeros((P, P), np.uint8), SIZE_MM, [5.0, 0.0], 0.0, 1.0, fill=255)
    assert (warped[:, :19] == 255).all() and (warped[:, 21:] == 0).all()


def edge_profile(gray: np.ndarray) -> np.ndarray:
    return 255.0 - gray[:, P // 2 - 20 : P // 2 + 20].astype(np.float64).mean(axis=1)


def test_blur_softens_edges_by_its_sigma():
    ink = np.zeros((P, P))
    ink[P // 2 :] = 1.0  # a straight edge across the page
    sharp, _ = apply(ink, SIZE_MM, neutral(), None)
    soft, _ = apply(ink, SIZE_MM, neutral(blur_mm=0.75), None)
    g0, g1 = np.diff(edge_profile(sharp)), np.diff(edge_profile(soft))
    assert g1.max() < 0.5 * g0.max()
    # the edge's derivative is the point spread function: its sigma is blur_mm
    win = slice(P // 2 - 20, P // 2 + 20)
    y = np.arange(P - 1)[win] * MPP
    w = np.clip(g1[win], 0, None)
    m = (w * y).sum() / w.sum()
    sigma = math.sqrt((w * (y - m) ** 2).sum() / w.sum())
    assert sigma == pytest.approx(0.75, rel=0.1)


def test_noise_is_seeded_and_has_the_set_sigma():
    ink = np.zeros((P, P))
    cfg = neutral(noise=3.0, paper_white=230.0)
    a, _ = apply(ink, SIZE_MM, cfg, np.random.default_rng(1))
    b, _ = apply(ink, SIZE_MM, cfg, np.random.default_rng(1))
    c, _ = apply(ink, SIZE_MM, cfg, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.5
    assert a.astype(np.float64).std() == pytest.approx(3.0, rel=0.2)
    assert a.astype(np.float64).mean() == pytest.approx(230.0, abs=0.2)


def test_gamma_moves_mid_tones_the_right_way():
    ink = np.full((P, P), 0.5)
    flat, _ = apply(ink, SIZE_MM, neutral(), None)
    dark, _ = apply(ink, SIZE_MM, neutral(gamma=2.0), None)
    light, _ = apply(ink, SIZE_MM, neutral(gamma=0.5), None)
    assert (flat == 128).all()  # round(127.5) to even
    assert (dark == round(255 * 0.25)).all()  # reflectance 0.5 ** 2
    assert (light == round(255 * math.sqrt(0.5))).all()
    # paper and full ink are fixed points of the tone curve
    ends = np.zeros((P, P))
    ends[:, P // 2 :] = 1.0
    g, _ = apply(ends, SIZE_MM, neutral(gamma=2.0, paper_white=240.0, ink_black=20.0), None)
    assert (g[:, : P // 2] == 240).all() and (g[:, P // 2 :] == 20).all()


def test_jpeg_is_lossy_but_close():
    ink = ellipse()
    raw, _ = apply(ink, SIZE_MM, neutral(), None)
    jpg, truth = apply(ink, SIZE_MM, neutral(jpeg_quality=60), None)
    assert truth["jpeg_quality"] == 60
    diff = np.abs(raw.astype(int) - jpg.astype(int))
    assert diff.max() > 0 and diff.mean() < 2.0


def test_structured_config():
    cfg = OmegaConf.structured(ScanConfig)
    cfg.shift_mm = [1.0, 2.0]
    obj = OmegaConf.to_object(cfg)
    assert obj == dataclasses.replace(ScanConfig(), shift_mm=[1.0, 2.0])
    # the DictConfig itself passes too (shift_mm a ListConfig)
    apply(np.zeros((P, P)), SIZE_MM, cfg, np.random.default_rng(0))


@pytest.mark.parametrize(
    "field, value",
    [
        ("blur_mm", -0.1),
        ("noise", 100.0),
        ("gamma", 0.0),
        ("shift_mm", [1.0]),
        ("shift_mm", [30.0, 0.0]),  # beyond half the 48 mm box
        ("rotation_deg", float("inf")),
        ("scale", 3.0),
        ("paper_white", 300.0),
        ("ink_black", 250.0),  # above paper_white
        ("jpeg_quality", 101),
        ("jpeg_quality", 50.5),
    ],
)
def test_bad_settings(field, value):
    cfg = dataclasses.replace(ScanConfig(enabled=True), **{field: value})
    with pytest.raises(TorchcalliError, match=rf"^twin\.scan\.{field} = .* use ") as exc:
        apply(np.zeros((P, P)), SIZE_MM, cfg, np.random.default_rng(0))
    assert "\n" not in str(exc.value)


def test_bad_images():
    with pytest.raises(TorchcalliError, match="square"):
        apply(np.zeros((P, P + 1)), SIZE_MM, ScanConfig(), None)
    with pytest.raises(TorchcalliError, match="NaN"):
        apply(np.full((P, P), np.nan), SIZE_MM, ScanConfig(), None)
