#!/usr/bin/env python3
"""Could the airframe's dynamics measure the AHRS tilt error the camera cannot? A lower bound.

    .venv/bin/python tools/tilt_observability.py [--altitude-m 100] [--velocity-noise 0.05]

For the paper scenario's simulator settings (AHRS roll/pitch bias, gusts, drag, frame rate) it
prints the best-case error of the tilt estimated from the velocity's response to the reported
tilt (streetnavd/sim/tilt_observability.py: a stationary Kalman filter with everything but the
bias and the gusts known), and what that leaves of the ``h * tilt`` position error, for a range
of gust strengths. Checked against Monte Carlo in tests/unit/test_tilt_observability.py.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--altitude-m", type=float, default=100.0, help="height over the ground (default 100)")
    ap.add_argument("--velocity-noise", type=float, default=0.05, metavar="M_S",
                    help="white noise of the camera's velocity per frame (default 0.05 m/s)")
    args = ap.parse_args()
    if not args.altitude_m > 0.0 or args.velocity_noise < 0.0:
        ap.error("--altitude-m must be > 0 and --velocity-noise >= 0")

    from streetnavd.sim.closed_loop import SimOptions
    from streetnavd.sim.fake_autopilot import FakeAutopilotConfig
    from streetnavd.sim.tilt_observability import TiltDynamicsModel, stationary_bias_error

    cfg, opts = FakeAutopilotConfig(), SimOptions()
    ahrs, wind = cfg.ahrs, cfg.wind
    prior = ahrs.roll_pitch_bias_std_rad
    print(f"AHRS roll/pitch bias {math.degrees(prior):.2f} deg std, tau {ahrs.roll_pitch_bias_tau_s:.0f} s; "
          f"drag {cfg.vehicle.drag_per_s} /s; frames {opts.frame_rate_hz:.0f} Hz; "
          f"velocity noise {args.velocity_noise} m/s; h = {args.altitude_m:.0f} m")
    print(f"{'gust std m/s':>12} {'tilt error deg':>15} {'of prior':>9} {'position m (per axis)':>22}")
    for gust in sorted({0.0, 0.1, 0.2, 0.35, 0.5, wind.gust_std_m_s, 1.0}):
        model = TiltDynamicsModel(prior, ahrs.roll_pitch_bias_tau_s, gust, wind.gust_tau_s, cfg.vehicle.drag_per_s,
                                  frame_hz=opts.frame_rate_hz, velocity_noise_m_s=args.velocity_noise,
                                  attitude_noise_std_rad=ahrs.roll_pitch_noise_std_rad)
        err = stationary_bias_error(model)
        mark = "  <- the simulator" if gust == wind.gust_std_m_s else ""
        print(f"{gust:12.2f} {math.degrees(err):15.3f} {err / prior:9.2f} "
              f"{args.altitude_m * math.tan(prior):10.2f} -> {args.altitude_m * math.tan(err):5.2f}{mark}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
