"""Colour mixtures and the person-mask edge refinement on pictures with known answers."""

import cv2
import numpy as np

from d3human_addon.core.prepare.colour_model import GaussianMixture, lab_features
from d3human_addon.core.prepare.person_mask import refine_person_mask
from d3human_addon.core.prepare.report import border_fraction, frame_ranges, iou


def test_mixture_separates_two_colour_sets():
    rng = np.random.default_rng(0)
    skin = np.clip(rng.normal((220, 170, 150), 8, (500, 3)), 0, 255).astype(np.uint8)
    cloth = np.concatenate([np.clip(rng.normal(c, 8, (300, 3)), 0, 255)
                            for c in ((30, 60, 160), (200, 30, 30))]).astype(np.uint8)
    a = GaussianMixture.fit(lab_features(skin), 3)
    b = GaussianMixture.fit(lab_features(cloth), 4)
    ratio_skin = a.log_likelihood(lab_features(skin)) - b.log_likelihood(lab_features(skin))
    ratio_cloth = a.log_likelihood(lab_features(cloth)) - b.log_likelihood(lab_features(cloth))
    assert (ratio_skin > 0).mean() > 0.98 and (ratio_cloth < 0).mean() > 0.98
    assert np.isclose(a.weights.sum(), 1.0)


def _figure(size=(320, 240)):
    """A blurred person-like figure (ellipse body, thin arm) and its exact mask."""
    h, w = size
    mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(mask, (w // 2, h // 2), (45, 120), 0, 0, 360, 1, -1)
    cv2.line(mask, (w // 2, h // 2 - 40), (w // 2 + 100, h // 2 - 100), 1, 7)
    hi = cv2.resize(mask, (w * 4, h * 4), interpolation=cv2.INTER_NEAREST).astype(np.float32)
    colour = np.array([200, 60, 40], np.float32)
    background = np.array([120, 140, 150], np.float32)
    alpha = cv2.resize(cv2.GaussianBlur(hi, (0, 0), 3.0), (w, h), interpolation=cv2.INTER_AREA)
    rgb = alpha[..., None] * colour + (1 - alpha[..., None]) * background
    rgb = np.clip(rgb + np.random.default_rng(1).normal(0, 2, rgb.shape), 0, 255)
    return rgb.astype(np.uint8), mask > 0


def test_refinement_moves_a_displaced_edge_back():
    rgb, truth = _figure()
    # MediaPipe-like: soft, and displaced by two pixels to the right.
    soft = cv2.GaussianBlur(truth.astype(np.float32), (0, 0), 2.0)
    prob = np.roll(soft, 2, axis=1)
    before = iou(prob > 0.5, truth)
    after = iou(refine_person_mask(rgb, prob), truth)
    assert after > before + 0.02 and after > 0.97, (before, after)


def test_report_helpers():
    person = np.zeros((10, 10), bool)
    person[5:, 3:6] = True                                   # touches the bottom row
    assert border_fraction(person, 5.0) == 3 / 5.0
    assert frame_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
