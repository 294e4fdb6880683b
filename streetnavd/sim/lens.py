"""The camera the simulator renders with is not the one the navigator was told about.

A user calibrates the camera once (a checkerboard, OpenCV's calibrateCamera) and gives the
navigator that model; the calibration is good, not exact. Typical residual errors: the focal
length to a few tenths of a percent (it scales every VO increment by the same factor, the way
a barometer offset does), the principal point to about half a pixel at this resolution (every
camera-derived position moves by ``h * dpp / f``, 0.1 m at 100 m), and the two focal lengths
not quite equal. :func:`true_camera` draws such a camera around the nominal one; the renderer
uses it, the navigator keeps the nominal model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from streetnavd.core.geometry import CameraModel


@dataclass(frozen=True)
class CalibrationErrorConfig:
    focal_rel_std: float = 0.005  # common focal length error (relative)
    aspect_rel_std: float = 0.001  # fx against fy
    principal_point_std_px: float = 0.5


@dataclass(frozen=True)
class LensDistortionConfig:
    """A small drone camera's lens (OpenCV's Brown-Conrady model, normalised coordinates): barrel
    distortion, k1 in -0.3..-0.1 at 300 px wide and f = 500 px (-1.8 % to -5.4 % of the radius at
    the frame's corner), a little k2, and the tangential terms of a lens not quite centred."""

    k1_range: tuple[float, float] = (-0.3, -0.1)
    k2_std: float = 0.05
    tangential_std: float = 5e-4
    #: What a checkerboard calibration leaves: the true lens is off the model by this much.
    k1_calibration_std: float = 0.005
    k2_calibration_std: float = 0.01


def with_lens_distortion(camera: CameraModel, config: LensDistortionConfig, rng: np.random.Generator) -> CameraModel:
    """The calibrated model of a camera with a distorting lens (what the navigator is given)."""
    k1 = rng.uniform(*config.k1_range)
    k2 = rng.normal(0.0, config.k2_std)
    p1, p2 = rng.normal(0.0, config.tangential_std, 2)
    return replace(camera, dist=(float(k1), float(k2), float(p1), float(p2), 0.0))


def true_camera(nominal: CameraModel, config: CalibrationErrorConfig, rng: np.random.Generator,
                lens: LensDistortionConfig | None = None) -> CameraModel:
    """The camera as it really is, given the calibrated model ``nominal`` (its distortion, if it
    has one, off by what a calibration leaves: ``lens``' calibration errors)."""
    focal = 1.0 + rng.normal(0.0, config.focal_rel_std)
    aspect = rng.normal(0.0, config.aspect_rel_std)
    dcx, dcy = rng.normal(0.0, config.principal_point_std_px, 2)
    true = replace(nominal, fx_px=nominal.fx_px * focal * (1.0 + aspect / 2.0),
                   fy_px=nominal.fy_px * focal * (1.0 - aspect / 2.0),
                   cx_px=nominal.cx_px + float(dcx), cy_px=nominal.cy_px + float(dcy))
    if nominal.has_distortion:
        lens = lens or LensDistortionConfig()
        k1, k2, p1, p2, k3 = nominal.dist
        true = replace(true, dist=(k1 + float(rng.normal(0.0, lens.k1_calibration_std)),
                                   k2 + float(rng.normal(0.0, lens.k2_calibration_std)), p1, p2, k3))
    return true


def calibration_error_report(nominal: CameraModel, true: CameraModel) -> dict:
    """What the navigator's camera model got wrong (simulator truth, for the report)."""
    out = {"fx_rel": round(true.fx_px / nominal.fx_px - 1.0, 5), "fy_rel": round(true.fy_px / nominal.fy_px - 1.0, 5),
           "cx_px": round(true.cx_px - nominal.cx_px, 3), "cy_px": round(true.cy_px - nominal.cy_px, 3)}
    if nominal.has_distortion or true.has_distortion:
        out["dist_model"] = [round(d, 5) for d in nominal.dist]
        out["dist_true"] = [round(d, 5) for d in true.dist]
    return out
