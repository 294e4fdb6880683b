"""What a template and a frame are compared by: one preprocessing, defined once, for both.

The map is another capture than the flight (other sun, tone curve, sensor, season): intensities
differ, the place's structure does not. ``orientation`` compares the direction of the grey-level
gradient, weighted by a saturating function of its strength: a kerb, a roof edge or a marking counts
about as much in a low-contrast JPEG map as in a crisp frame, and a tone curve or a contrast change
(monotonic in the grey level) changes no direction. Compared by TM_CCORR_NORMED over both channels,
the score is the strength-weighted mean cosine of the angle between the two gradient fields.

``intensity`` is the grey level itself, compared by TM_CCOEFF_NORMED (the paper's NCC).

tools/gap_match_probe.py: with the true alignment both find the place on every frame at every map
gap; the orientation's best other peak is 0.42-0.48 of the true one against 0.62-0.69 for intensity.
"""

from __future__ import annotations

import cv2
import numpy as np

APPEARANCES = ("intensity", "orientation")

#: Gradient strength (Sobel of a 1 px Gaussian, grey levels per px) at which the weight is a half.
GRADIENT_HALF_WEIGHT = 20.0
GRADIENT_SMOOTHING_PX = 1.0


def represent(gray: np.ndarray, appearance: str) -> np.ndarray:
    """``gray`` (uint8 or float) in the form :func:`method` compares."""
    if appearance == "intensity":
        return gray
    if appearance != "orientation":
        raise ValueError(f"unknown appearance {appearance!r} (known: {', '.join(APPEARANCES)})")
    f = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), GRADIENT_SMOOTHING_PX)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    mag = cv2.magnitude(gx, gy)
    k = 1.0 / (mag + GRADIENT_HALF_WEIGHT)  # w / mag with w = mag / (mag + half)
    return cv2.merge([gx * k, gy * k])


def method(appearance: str) -> int:
    return cv2.TM_CCOEFF_NORMED if appearance == "intensity" else cv2.TM_CCORR_NORMED
