#!/usr/bin/env python3
"""What the autopilot's tilt error is made of: the closed loop again with one error source at a time removed.

    .venv/bin/python tools/tilt_sources.py [--seed 2] [--cases all|NAME,...] [--jobs 2]

Most of the estimate's error is the autopilot's roll/pitch error times the height
(report key ``attitude_error_budget``): VO and every landmark fix level the frame with ATTITUDE, so
they share it. The fake autopilot's EKF (streetnavd/sim/autopilot_ekf.py) makes that error from
its IMU errors, its heading error and what it is told about the position. This tool flies the paper
scenario (season map gap) with those sources switched off one after another and prints, per case,
the estimate's rms / max against truth, the tilt budget (the part of the error that the attitude
error alone makes, and the rest) and the EKF's lean when the mission starts (after the climb).

Cases (diagnostics only; the daemon never sees truth in a real flight or in ``streetnavd sim``):

- ``flown``: the default simulation.
- ``truth_sent``: the autopilot is sent the simulator's true position at each frame's exposure
  instead of the daemon's estimate (everything else the daemon sends is its own).
- ``truth_tight``: as ``truth_sent``, told 0.3 m of error (not the 4 m floor) and with
  ``VISO_DELAY_MS`` matched to the measured latency + processing: the best position an EKF gets.
- ``no_compass_error``: ``truth_tight`` with a perfect AHRS heading (no offset, wander, field).
- ``perfect_imu``: ``no_compass_error`` with no accelerometer or gyro bias or noise.
- ``no_gyro_bias``: the default simulation with the x/y gyros' turn-on bias at zero.
- ``no_bias_states``: the default simulation with an EKF that does not learn the x/y gyro bias (the
  fake's filter before session 21; EKF3 has the states: docs/arducopter.md 4e).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CASES = ("flown", "truth_sent", "truth_tight", "no_compass_error", "perfect_imu", "no_gyro_bias", "no_bias_states")
PERFECT_IMU = {"gyro_bias_std_rad_s": 0.0, "gyro_noise_rad_s_per_sqrt_hz": 0.0, "accel_bias_std_m_s2": 0.0}


def _case_settings(case: str) -> dict:
    truth = case in ("truth_sent", "truth_tight", "no_compass_error", "perfect_imu")
    tight = case in ("truth_tight", "no_compass_error", "perfect_imu")
    return {"truth": truth, "tight": tight,
            "perfect_compass": case in ("no_compass_error", "perfect_imu"),
            "ekf": {"perfect_imu": PERFECT_IMU, "no_gyro_bias": {"gyro_bias_std_rad_s": 0.0},
                    "no_bias_states": {"learn_xy_gyro_bias": False}}.get(case, {})}


def run_case(seed: int, case: str, viso_delay_ms: float | None = None) -> dict:
    """One flight with ``case``'s sources removed: its report figures and the EKF's lean at the start."""
    from streetnavd.core import navigator as navmod
    from streetnavd.log import configure_logging
    from streetnavd.onboard import daemon as daemon_mod
    from streetnavd.onboard import vehicle_link as link_mod
    from streetnavd.sim import fake_autopilot as fa
    from streetnavd.sim.closed_loop import SimOptions, run_simulation
    from streetnavd.sim.scenarios import build_scenario
    from streetnavd.sim.sensors import AhrsErrorConfig

    configure_logging("warning", json=True, stream=sys.stderr)  # the flights' warnings, not their progress
    cs = _case_settings(case)
    autopilots: list = []
    original_init = fa.FakeAutopilot.__init__

    def init(self, cfg, *a, **k):
        if cs["perfect_compass"]:
            cfg = dataclasses.replace(cfg, ahrs=AhrsErrorConfig.perfect())
        if cs["ekf"]:
            cfg = dataclasses.replace(cfg, ekf=dataclasses.replace(cfg.ekf, **cs["ekf"]))
        original_init(self, cfg, *a, **k)
        autopilots.append(self)

    fa.FakeAutopilot.__init__ = init
    truth_at_exposure: dict = {}
    if cs["truth"]:
        publish, send = daemon_mod.DaemonCore.publish, link_mod.VehicleLink.send_estimate

        def publish_with_truth(self, frame, result, now_s, frame_ms=None, truth_ned=None):
            truth_at_exposure["ned"] = truth_ned
            return publish(self, frame, result, now_s, frame_ms, truth_ned)

        def send_truth(self, usec, north_m, east_m, *a, **k):
            ned = truth_at_exposure.get("ned")
            if ned is not None:
                north_m, east_m = ned[0], ned[1]
            return send(self, usec, north_m, east_m, *a, **k)

        daemon_mod.DaemonCore.publish = publish_with_truth
        link_mod.VehicleLink.send_estimate = send_truth
    leans: list = []
    step = navmod.Navigator.step

    def step_and_lean(self, *a, **k):
        r = step(self, *a, **k)
        if autopilots:
            leans.append((r.flying, autopilots[-1]._ekf.lean_rad()))
        return r

    navmod.Navigator.step = step_and_lean
    opts = {}
    if cs["tight"]:
        opts["estimate_error_floor_m"] = 0.3
        if viso_delay_ms is not None:
            opts["autopilot_params"] = {"VISO_DELAY_MS": viso_delay_ms}
    sc = build_scenario("paper", seed, map_gap="season")
    res = run_simulation(sc, SimOptions(seed=seed, render_ahead=False, **opts))
    r = res.report
    start = next((lean for flying, lean in leans if flying), (math.nan, math.nan))
    return {"case": case, "rms_m": r["rms_error_m"], "max_m": r["max_error_m"],
            "tilt_rms_m": r["attitude_error_budget"]["tilt_rms_m"],
            "rest_rms_m": r["attitude_error_budget"]["rest_rms_m"],
            "lean_at_start_deg": [round(math.degrees(x), 2) for x in start],
            "recommended_viso_delay_ms": r["estimate_delay"].get("recommended_ms")
            if isinstance(r.get("estimate_delay"), dict) else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=2, help="scenario seed (default 2: a tilt-dominated flight)")
    ap.add_argument("--cases", default="all", help=f"comma-separated, of: {', '.join(CASES)} (default all)")
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object per case")
    args = ap.parse_args()
    cases = list(CASES) if args.cases == "all" else [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        ap.error(f"unknown case(s) {bad}; choose from {', '.join(CASES)}")
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    # Each case patches the simulator's classes: each runs in a fresh interpreter of its own.
    # The tight cases match VISO_DELAY_MS to what the flown case's daemon recommends.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx, max_tasks_per_child=1) as pool:
        first = pool.submit(run_case, args.seed, "flown").result()
        delay = first.get("recommended_viso_delay_ms")
        rest = [c for c in cases if c != "flown"]
        results = [first, *pool.map(run_case, [args.seed] * len(rest), rest, [delay] * len(rest))]
    results = [r for r in results if r["case"] in cases]
    if args.json:
        for r in results:
            print(json.dumps(r))
        return 0
    print(f"seed {args.seed}, paper, map gap season (VISO_DELAY_MS for the tight cases: {delay})")
    print(f"{'case':18s} {'rms m':>7s} {'max m':>7s} {'tilt rms m':>11s} {'rest rms m':>11s}  lean at start n/e deg")
    for r in results:
        print(f"{r['case']:18s} {r['rms_m']:7.3f} {r['max_m']:7.3f} {r['tilt_rms_m']:11.3f} {r['rest_rms_m']:11.3f}"
              f"  {r['lean_at_start_deg'][0]:+.2f} / {r['lean_at_start_deg'][1]:+.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
