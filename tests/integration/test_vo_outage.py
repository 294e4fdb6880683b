"""Issue 8 item 4 end to end: VO fails in flight (fog) -> a hold at the autopilot, never a jump.

The closed loop of ``streetnavd sim`` (real navigator, rendered city, fake autopilot over UDP)
with the camera washed out for 4 s while the vehicle cruises a leg: the frames look healthy to
the camera checks (not dark, bright or frozen), so it is VO that must see it has nothing to
track. What is asserted is measured: the vehicle's true speed (the fake autopilot's dynamics),
the commanded velocity the daemon sent, and the estimate against truth.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from streetnavd.sim.camera_faults import CameraFault
from streetnavd.sim.closed_loop import SimOptions, run_simulation

pytestmark = pytest.mark.slow

#: Mid-leg wp1 -> wp2 on the fitted ArduCopter dynamics (seed 0), 6 s: from 7-8 m/s the stop takes
#: 1 s (VO lost) + the 3 m/s^2 ramp + the vehicle's lag, so a 4 s fog ended before the hold. Since the
#: fake autopilot arms 24.2 s after boot as ArduCopter SITL does (it armed at 3 s before), 21.2 s later.
FOG_S = (83.2, 89.2)


@pytest.fixture(scope="module")
def foggy(paper, tmp_path_factory):
    out = tmp_path_factory.mktemp("fog")
    res = run_simulation(paper, SimOptions(seed=0, max_time_s=106.0, log_dir=out,
                                           camera_faults=(CameraFault("fog", *FOG_S),)))
    with open(out / "track.diagnostics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return res, rows


def _f(rows, key):
    return np.array([float(r[key]) if r[key] != "" else math.nan for r in rows])


def _arrival_s(res, rows):
    """When each logged frame reached the daemon: the fog is on the frames that arrive in FOG_S,
    rows are stamped with the exposure, the camera's latency earlier (core/time_offset.py)."""
    return _f(rows, "t_s") + res.report["camera_latency_used_ms"] / 1000.0


def test_fog_is_a_vo_failure_not_a_camera_failure(foggy):
    res, rows = foggy
    nav = res.report["navigation"]
    assert nav["vo_lost_events"] == 1
    assert nav["longest_vo_outage_s"] == pytest.approx(FOG_S[1] - FOG_S[0], abs=0.2)
    assert res.report["daemon"].get("camera_failures", 0) == 0
    t, ok = _arrival_s(res, rows), _f(rows, "vo_ok")
    during = (t > FOG_S[0] + 0.1) & (t < FOG_S[1] - 0.005)
    assert during.sum() >= 70 and not ok[during].any()  # every fog frame failed VO, with a reason
    assert all(rows[i]["vo_reason"] for i in np.flatnonzero(during))


def test_the_vehicle_holds_during_the_outage_and_flies_on_after(foggy):
    res, rows = foggy
    t = _arrival_s(res, rows)
    n, e = _f(rows, "truth_north_m"), _f(rows, "truth_east_m")
    speed = np.hypot(np.gradient(n, t), np.gradient(e, t))
    cmd = np.hypot(_f(rows, "vn_cmd_m_s"), _f(rows, "ve_cmd_m_s"))
    before = (t > FOG_S[0] - 2.0) & (t < FOG_S[0])
    assert np.median(speed[before]) > 3.0, "the fog must come while cruising"
    # VO lost after 1 s, then a stop ramp: zero commanded within 1 s + speed / 3 m/s^2 + margin.
    zero_by = FOG_S[0] + 1.0 + float(np.median(speed[before])) / 3.0 + 0.5
    held = (t > zero_by) & (t < FOG_S[1])
    assert held.any() and cmd[held].max() < 0.05
    assert np.median(speed[held]) < 0.25 * np.median(speed[before])  # it brakes (see the next test)
    after = t > FOG_S[1] + 2.0
    assert np.median(speed[after]) > 3.0  # VO back: the mission goes on


def test_the_hold_stays_put_and_the_error_stays_small(foggy):
    res, rows = foggy
    t = _arrival_s(res, rows)
    n, e = _f(rows, "truth_north_m"), _f(rows, "truth_east_m")
    speed = np.hypot(np.gradient(n, t), np.gradient(e, t))
    before = (t > FOG_S[0] - 2.0) & (t < FOG_S[0])
    zero_by = FOG_S[0] + 1.0 + float(np.median(speed[before])) / 3.0 + 0.5
    held = (t > zero_by) & (t < FOG_S[1])
    err = _f(rows, "error_m")
    window = (t > FOG_S[0] - 1.0) & (t < FOG_S[1] + 3.0)
    growth = err[window].max() - err[(t > FOG_S[0] - 1) & (t < FOG_S[0])].max()
    # An expected failure from session 20 to 22 (the fitted EKF3 stand-in: the autopilot's velocity
    # drifted by 1.2 m/s in the hold, the error grew by 1.61 m); met again since session 23's
    # re-anchoring on large landmark corrections (streetnavd.onboard.reanchor): the EKF no longer
    # leans to explain the last landmark's correction before the leg.
    print(f"\nhold: median speed {np.median(speed[held]):.2f} m/s, error growth {growth:.2f} m")
    assert np.median(speed[held]) < 0.8 and growth < 2.0


def test_no_jump_and_a_bounded_error_through_the_outage(foggy):
    res, rows = foggy
    t = _arrival_s(res, rows)
    rep_n, rep_e = _f(rows, "reported_north_m"), _f(rows, "reported_east_m")
    err = _f(rows, "error_m")
    window = (t > FOG_S[0] - 1.0) & (t < FOG_S[1] + 3.0)
    step = np.hypot(np.diff(rep_n[window]), np.diff(rep_e[window]))
    assert step.max() < 0.8  # 20 Hz frames at <= 10 m/s: 0.5 m a frame, nothing more
    # Dead reckoning follows the stop as commanded (the vehicle's velocity lag), then VO again.
    print(f"\nfog {FOG_S}: error before {err[(t > FOG_S[0] - 1) & (t < FOG_S[0])].max():.2f} m, "
          f"max through the outage {err[window].max():.2f} m, largest reported step {step.max():.3f} m")
    before_max = err[(t > FOG_S[0] - 1) & (t < FOG_S[0])].max()
    # Bounded: dead reckoning follows the stop as commanded. (How small it should be: the
    # test above; coasting on the last VO velocity had added 5 m over 4 s on the old fake.)
    assert err[window].max() - before_max < 5.0
