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

import math

import cv2
import numpy as np

APPEARANCES = ("intensity", "orientation")

#: Gradient strength (Sobel of a 1 px Gaussian, grey levels per px) at which the weight is a half.
GRADIENT_HALF_WEIGHT = 20.0
GRADIENT_SMOOTHING_PX = 1.0
#: The "orientation" representation: (rows, columns, (gx, gy)).
ORIENTATION_SHAPE_TAIL = (2,)
#: matchTemplate's normalisation: a ratio up to this far past +-1 is rounding (-> +-1); beyond it
#: the denominator was ~0 (a flat window) and the score is 0.
MATCH_ROUNDING_BOUND = 1.125


def represent(gray: np.ndarray, appearance: str) -> np.ndarray:
    """``gray`` (uint8 or float) in the form :func:`method` compares."""
    if appearance == "intensity":
        return gray
    if appearance != "orientation":
        raise ValueError(f"unknown appearance {appearance!r} (known: {', '.join(APPEARANCES)})")
    f = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), GRADIENT_SMOOTHING_PX)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    # Not cv2.magnitude: its SIMD path rounds differently with the buffers' alignment (last bit),
    # so the same frame could score differently from run to run; this is exact IEEE arithmetic.
    mag = np.sqrt(gx * gx + gy * gy)
    k = 1.0 / (mag + GRADIENT_HALF_WEIGHT)  # w / mag with w = mag / (mag + half)
    return cv2.merge([gx * k, gy * k])


def method(appearance: str) -> int:
    return cv2.TM_CCOEFF_NORMED if appearance == "intensity" else cv2.TM_CCORR_NORMED


def fast_dft_size(n: int) -> int:
    """The smallest DFT length >= ``n`` of the form 2^a, 2^a 3 or 2^a 5: OpenCV's DFT is about twice
    as fast on those as on other 5-smooth lengths (64 against 60, 128 against 108)."""
    best = None
    for odd in (1, 3, 5):
        m = odd
        while m < n:
            m *= 2
        best = m if best is None else min(best, m)
    return best


class Correlation:
    """``cv2.matchTemplate(patch, template, method(appearance))`` for patches of one shape, faster.

    For "orientation" the two channels (gx, gy) are read as one complex field z = gx + i gy: the
    real part of sum(z_patch * conj(z_template)) over the overlap is sum(gx gx' + gy gy'), the
    numerator of TM_CCORR_NORMED, so one complex DFT of the patch, a product with the template's
    spectrum (computed once, for this patch shape) and one inverse give all of it; the window
    energies come from an integral image, and near-zero denominators are treated as
    ``matchTemplate`` does. The same numbers as ``matchTemplate`` to float32 rounding, in about
    half its time on the matcher's windows. "intensity" calls ``matchTemplate``.
    """

    def __init__(self, template_repr: np.ndarray, appearance: str, patch_shape: tuple[int, int]):
        self.template = template_repr
        self.method = method(appearance)
        self.patch_shape = (int(patch_shape[0]), int(patch_shape[1]))
        th, tw = template_repr.shape[:2]
        self._res_shape = (self.patch_shape[0] - th + 1, self.patch_shape[1] - tw + 1)
        self._spectral = (appearance == "orientation" and template_repr.shape[2:] == ORIENTATION_SHAPE_TAIL
                          and min(self._res_shape) > 0)
        if not self._spectral:
            return
        n = (fast_dft_size(self.patch_shape[0]), fast_dft_size(self.patch_shape[1]))
        padded = np.zeros((n[0], n[1], 2), np.float32)
        padded[:th, :tw] = template_repr
        self._template_spectrum = cv2.dft(padded, flags=cv2.DFT_COMPLEX_OUTPUT)
        self._template_norm = math.sqrt(float(np.sum(template_repr.astype(np.float64) ** 2)))
        self._buffer = np.zeros((n[0], n[1], 2), np.float32)  # the patch, zero-padded to the DFT size

    def __call__(self, patch_repr: np.ndarray) -> np.ndarray:
        if not self._spectral:
            return cv2.matchTemplate(patch_repr, self.template, self.method)
        ph, pw = self.patch_shape
        if patch_repr.shape[:2] != self.patch_shape:
            raise ValueError(f"patch {patch_repr.shape[:2]} is not {self.patch_shape}")
        th, tw = self.template.shape[:2]
        rh, rw = self._res_shape
        self._buffer[:ph, :pw] = patch_repr
        spectrum = cv2.mulSpectrums(cv2.dft(self._buffer, flags=cv2.DFT_COMPLEX_OUTPUT), self._template_spectrum,
                                    0, conjB=True)
        num = cv2.idft(spectrum, flags=cv2.DFT_SCALE | cv2.DFT_COMPLEX_OUTPUT)[:rh, :rw, 0]
        sq = cv2.integral2(patch_repr, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)[1]
        energy = sq[th:, tw:] - sq[:rh, tw:] - sq[th:, :rw] + sq[:rh, :rw]  # (rh, rw, 2): per channel
        t = np.maximum(np.sqrt(energy[..., 0] + energy[..., 1]) * self._template_norm, 1e-30).astype(np.float32)
        out = cv2.divide(np.ascontiguousarray(num), t)
        lo, hi = cv2.minMaxLoc(out)[:2]
        if lo <= -1.0 or hi >= 1.0:
            # As matchTemplate: past +-1 by rounding -> +-1; far past (t ~ 0) -> 0.
            a = np.abs(out)
            out = np.where(a < 1.0, out, np.where(a < MATCH_ROUNDING_BOUND, np.sign(out), 0.0)).astype(np.float32)
        return out
