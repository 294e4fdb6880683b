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


def true_camera(nominal: CameraModel, config: CalibrationErrorConfig, rng: np.random.Generator) -> CameraModel:
    """The camera as it really is, given the calibrated model ``nominal``."""
    focal = 1.0 + rng.normal(0.0, config.focal_rel_std)
    aspect = rng.normal(0.0, config.aspect_rel_std)
    dcx, dcy = rng.normal(0.0, config.principal_point_std_px, 2)
    return replace(nominal, fx_px=nominal.fx_px * focal * (1.0 + aspect / 2.0),
                   fy_px=nominal.fy_px * focal * (1.0 - aspect / 2.0),
                   cx_px=nominal.cx_px + float(dcx), cy_px=nominal.cy_px + float(dcy))


def calibration_error_report(nominal: CameraModel, true: CameraModel) -> dict:
    """What the navigator's camera model got wrong (simulator truth, for the report)."""
    return {"fx_rel": round(true.fx_px / nominal.fx_px - 1.0, 5), "fy_rel": round(true.fy_px / nominal.fy_px - 1.0, 5),
            "cx_px": round(true.cx_px - nominal.cx_px, 3), "cy_px": round(true.cy_px - nominal.cy_px, 3)}
