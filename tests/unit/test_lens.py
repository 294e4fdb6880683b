"""The simulator's camera is not the calibrated model the navigator is given (streetnavd.sim.lens)."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vo import VisualOdometry
from streetnavd.sim.lens import CalibrationErrorConfig, calibration_error_report, true_camera
from streetnavd.sim.render import Renderer
from streetnavd.sim.trajectory import straight_segment


def test_true_camera_errors_have_the_configured_spread():
    nominal = CameraModel.default(300, 300)
    cfg = CalibrationErrorConfig()
    draws = [calibration_error_report(nominal, true_camera(nominal, cfg, np.random.default_rng([s, 9001])))
             for s in range(2000)]
    fx = np.array([d["fx_rel"] for d in draws])
    cx = np.array([d["cx_px"] for d in draws])
    assert np.std(fx) == pytest.approx(cfg.focal_rel_std, rel=0.1)
    assert np.std(cx) == pytest.approx(cfg.principal_point_std_px, rel=0.1)
    assert abs(np.mean(fx)) < 0.0005
    a = true_camera(nominal, cfg, np.random.default_rng([3, 9001]))
    assert a == true_camera(nominal, cfg, np.random.default_rng([3, 9001]))  # deterministic per seed
    assert (a.width_px, a.height_px, a.dist) == (nominal.width_px, nominal.height_px, nominal.dist)


@pytest.mark.slow
def test_a_focal_length_error_scales_what_vo_reads(world0):
    """Frames from a camera 2 % shorter in focal length than its model: VO, exact attitude and
    altitude, reads the distance about 2 % short; from the exact camera it does not."""
    nominal = CameraModel.default(300, 300)
    short = CameraModel.default(300, 300, focal_px=nominal.fx_px * 0.98)
    traj = straight_segment((-100.0, 50.0), 0.3, 10.0, 100, 10.0, 100.0, 7.0, 0.0, seed=1)
    truth = float(np.linalg.norm(traj[-1].pose.position_ned()[:2] - traj[0].pose.position_ned()[:2]))
    ratios = {}
    for name, lens in (("exact", nominal), ("short", short)):
        rend = Renderer(world0, lens, seed=1)
        vo = VisualOdometry(nominal)
        total = np.zeros(3)
        for s in traj:
            p = s.pose
            r = vo.step(rend.render(p, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s), p.roll_rad, p.pitch_rad,
                        p.yaw_rad, p.alt_m, s.t_s)
            if r.ok:
                total += r.delta_ned_m
        ratios[name] = float(np.linalg.norm(total[:2])) / truth
    print(f"\nVO distance / truth: exact camera {ratios['exact']:.4f}, focal 2 % short {ratios['short']:.4f}")
    assert ratios["short"] - ratios["exact"] == pytest.approx(-0.02, abs=0.005)
