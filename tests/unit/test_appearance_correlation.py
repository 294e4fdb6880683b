"""core/appearance: the spectral correlation is matchTemplate's, and the representation does not
depend on where its buffers happen to sit in memory (the flights must repeat digit for digit)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from streetnavd.core.appearance import (
    GRADIENT_HALF_WEIGHT,
    GRADIENT_SMOOTHING_PX,
    Correlation,
    fast_dft_size,
    method,
    represent,
)


def _texture(seed: int = 0, size: int = 300) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((size, size)) * 255).astype(np.uint8), (0, 0), 2.0)
    img[:40, :] = 90  # a flat band: windows with no gradient at all
    for _ in range(30):
        x, y = rng.integers(0, size - 40, 2)
        cv2.rectangle(img, (int(x), int(y)), (int(x) + 35, int(y) + 20), int(rng.integers(0, 255)), -1)
    return img


@pytest.mark.parametrize(("patch", "tpl"), [(56, 50), (106, 100), (160, 100), (121, 100)])
def test_the_spectral_correlation_is_matchtemplates(patch, tpl):
    img = _texture()
    t_repr = represent(img[120:120 + tpl, 130:130 + tpl], "orientation")
    corr = Correlation(t_repr, "orientation", (patch, patch))
    for y, x in ((0, 0), (10, 30), (90, 100), (300 - patch, 300 - patch)):
        p_repr = represent(img[y:y + patch, x:x + patch], "orientation")
        want = cv2.matchTemplate(p_repr, t_repr, method("orientation"))
        got = corr(p_repr)
        assert got.shape == want.shape and got.dtype == np.float32
        assert float(np.abs(got - want).max()) < 2e-5
        assert np.unravel_index(got.argmax(), got.shape) == np.unravel_index(want.argmax(), want.shape)


def test_a_patch_without_gradient_scores_zero_as_in_matchtemplate():
    img = _texture()
    t_repr = represent(img[120:170, 130:180], "orientation")
    flat = np.zeros((56, 56, 2), np.float32)
    assert np.array_equal(Correlation(t_repr, "orientation", (56, 56))(flat),
                          cv2.matchTemplate(flat, t_repr, method("orientation")))


def test_intensity_is_matchtemplate_itself():
    img = _texture()
    tpl = img[120:170, 130:180]
    patch = img[100:190, 110:200]
    assert np.array_equal(Correlation(tpl, "intensity", patch.shape)(patch),
                          cv2.matchTemplate(patch, tpl, cv2.TM_CCOEFF_NORMED))


def test_fast_dft_sizes():
    assert [fast_dft_size(n) for n in (50, 56, 64, 65, 106, 160, 161)] == [64, 64, 64, 80, 128, 160, 192]


def _at_offset(a: np.ndarray, offset: int) -> np.ndarray:
    """A copy of ``a`` whose data starts ``offset`` bytes past a 64-byte boundary."""
    buf = np.empty(a.nbytes + 128, np.uint8)
    start = (64 - buf.ctypes.data % 64) % 64 + offset
    out = buf[start:start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def _weighting(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """The representation's gradient weighting in plain IEEE float32 arithmetic."""
    k = 1.0 / (np.sqrt(gx * gx + gy * gy) + GRADIENT_HALF_WEIGHT)
    return cv2.merge([gx * k, gy * k])


def test_the_representation_does_not_depend_on_memory_alignment():
    """cv2.magnitude rounds its last bit by the alignment of its buffers (its SIMD path), and the
    numpy buffers OpenCV's Python binding writes into are only 16-byte aligned: the same frame
    scored differently from run to run, and the closed loop made flights of it (seed 0 rms
    1.00-1.07 m with one byte allocated more or less at start). The representation is exact
    IEEE arithmetic instead: the same bits wherever its buffers sit."""
    img = _texture(3)
    for size in (56, 106, 160, 300):
        g = img[:size, :size]
        f = cv2.GaussianBlur(g.astype(np.float32), (0, 0), GRADIENT_SMOOTHING_PX)
        gx, gy = cv2.Sobel(f, cv2.CV_32F, 1, 0), cv2.Sobel(f, cv2.CV_32F, 0, 1)
        want = represent(g, "orientation")
        for off in (0, 4, 8, 16, 32, 48):
            assert np.array_equal(_weighting(_at_offset(gx, off), _at_offset(gy, off)), want)
