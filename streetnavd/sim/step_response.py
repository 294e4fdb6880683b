"""Step-response metrics of a GUIDED setpoint sequence, and its replay through the fake's airframe.

The system-identification flights of real ArduCopter SITL (``shared/data/sitl/sysid``, described in
its RESULTS.md) send a scripted sequence of SET_POSITION_TARGET_LOCAL_NED velocity steps (type_mask
3527, yaw ignored) and yaw steps (type_mask 2503) and log SITL's truth (SIM_STATE). This module

- reads such a flight (:func:`load_sitl_flight`): the setpoints as sent, the segments, the truth;
- replays the same setpoints, at the same times, through the fake autopilot's pure flight-mode logic
  and airframe (:func:`replay`: :class:`~streetnavd.sim.autopilot_control.FlightControl` +
  :class:`~streetnavd.sim.vehicle.Vehicle` at 200 Hz, the belief = the truth, no sockets);
- computes the same metrics on either trace (:func:`sequence_metrics`), exactly as RESULTS.md
  defines them ("How the numbers are computed"): on the truth velocity along the step axis,
  y = (v - v_before) / (v_cmd - v_before) with v_before the mean over the 0.5 s before the
  segment's first setpoint; delay = first y >= 0.1; rise = t(y >= 0.9) - delay; overshoot =
  max(y) - 1 (0 if it never gets there); peak acceleration = max |dv/dt| on a 50 Hz grid after a
  0.2 s moving average; max tilt = max acos(cos roll cos pitch). Yaw steps the same on the heading
  (t10, t90, overshoot) with the peak body yaw rate; the turn into the travel direction on
  velocity-only segments the same with the turn actually made as the step.

Times are seconds from the first setpoint of the sequence. Pure numpy; reading a flight is the
only file access.
"""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from streetnavd.mavlink.constants import CopterMode
from streetnavd.sim.autopilot_control import Belief, FlightControl
from streetnavd.sim.autopilot_params import ParamTable
from streetnavd.sim.vehicle import Vehicle, VehicleConfig

#: SET_POSITION_TARGET_LOCAL_NED type_mask bit: yaw ignored.
_IGNORE_YAW = 1024
#: Velocity-step segments of the sysid sequence, in flight order.
VELOCITY_STEPS = ("vx+5", "vx+10", "stop1", "vy+5", "stop2", "vx-10", "stop3", "vx+5_pre_silence")
#: Commanded yaw steps (type_mask 2503).
YAW_STEPS = ("yaw+90", "yaw_back")
#: A velocity-only segment counts as a turn into the travel direction above this heading change.
TURN_MIN_RAD = math.radians(20.0)
#: Speed under which the vehicle counts as stopped after the setpoints end (RESULTS.md).
STOPPED_M_S = 0.1
#: Metres per 1e-7 deg of latitude (ArduPilot's flat earth, LOCATION_SCALING_FACTOR).
_M_PER_E7_DEG = 0.011131884502145034


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as sent: time, velocity NED, yaw (None when ignored)."""

    t_s: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yaw_rad: float | None


@dataclass(frozen=True)
class Segment:
    """One segment of the sequence: starts at its first setpoint (or its logged start if none)."""

    name: str
    t_s: float
    duration_s: float
    type_mask: int | None
    vn_m_s: float
    ve_m_s: float
    yaw_rad: float | None


@dataclass(frozen=True)
class Sequence:
    """What was sent, and when: the replay input."""

    setpoints: tuple[Setpoint, ...]
    segments: tuple[Segment, ...]
    #: True heading at the first setpoint (the replay starts there).
    start_yaw_rad: float
    t_end_s: float

    def segment(self, name: str) -> Segment:
        for seg in self.segments:
            if seg.name == name:
                return seg
        raise KeyError(name)


@dataclass(frozen=True)
class Trace:
    """A truth time series: NE position and velocity, attitude, body yaw rate."""

    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    vn_m_s: np.ndarray
    ve_m_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray


# ---------------------------------------------------------------------- reading a SITL flight


def load_sitl_flight(folder: Path) -> tuple[Sequence, Trace]:
    """The sequence sent (sent.jsonl, segments.jsonl) and SITL's truth (SIM_STATE in obs.jsonl.gz)."""
    folder = Path(folder)
    sent = [json.loads(line) for line in (folder / "sent.jsonl").read_text().splitlines() if line.strip()]
    logged = [json.loads(line) for line in (folder / "segments.jsonl").read_text().splitlines() if line.strip()]
    t0 = float(sent[0]["tm"])
    trace = _load_truth(folder / "obs.jsonl.gz", t0)
    setpoints = tuple(
        Setpoint(
            t_s=float(m["tm"]) - t0,
            vn_m_s=float(m["vx"]),
            ve_m_s=float(m["vy"]),
            vd_m_s=float(m["vz"]),
            yaw_rad=None if int(m["type_mask"]) & _IGNORE_YAW else float(m["yaw"]),
        )
        for m in sent
    )
    first_sent: dict[str, float] = {}
    for m in sent:
        first_sent.setdefault(m["seg"], float(m["tm"]) - t0)
    segments = []
    end_s = None
    for m in logged:
        if m["seg"] == "END":
            end_s = float(m["tm"]) - t0
            continue
        segments.append(
            Segment(
                name=m["seg"],
                t_s=first_sent.get(m["seg"], float(m["tm"]) - t0),
                duration_s=float(m["dur"]),
                type_mask=None if m.get("type_mask") is None else int(m["type_mask"]),
                vn_m_s=float(m.get("vx") or 0.0),
                ve_m_s=float(m.get("vy") or 0.0),
                yaw_rad=None if m.get("yaw") is None else float(m["yaw"]),
            )
        )
    if end_s is None:
        end_s = segments[-1].t_s + segments[-1].duration_s
    start_yaw = float(np.interp(0.0, trace.t_s, np.unwrap(trace.yaw_rad)))
    return Sequence(tuple(setpoints), tuple(segments), math.remainder(start_yaw, 2 * math.pi), end_s), trace


def sequence_to_dict(sequence: Sequence) -> dict:
    """The sequence as its segments and setpoint period (enough to rebuild it, see sequence_from_dict)."""
    times = np.array([sp.t_s for sp in sequence.setpoints])
    return {
        "setpoint_period_s": round(float(np.median(np.diff(times))), 6),
        "start_yaw_rad": round(sequence.start_yaw_rad, 6),
        "t_end_s": round(sequence.t_end_s, 4),
        "segments": [
            {"name": seg.name, "t_s": round(seg.t_s, 4), "duration_s": seg.duration_s, "type_mask": seg.type_mask,
             "vn_m_s": seg.vn_m_s, "ve_m_s": seg.ve_m_s, "yaw_rad": seg.yaw_rad}
            for seg in sequence.segments
        ],
    }


def sequence_from_dict(data: Mapping) -> Sequence:
    """Rebuild a sequence: every segment with a type_mask sends its setpoint each period from its start."""
    period = float(data["setpoint_period_s"])
    segments = tuple(
        Segment(m["name"], float(m["t_s"]), float(m["duration_s"]), m["type_mask"], float(m["vn_m_s"]),
                float(m["ve_m_s"]), m["yaw_rad"])
        for m in data["segments"]
    )
    setpoints = []
    for seg in segments:
        if seg.type_mask is None:
            continue
        yaw = None if seg.type_mask & _IGNORE_YAW else seg.yaw_rad
        for k in range(math.ceil(seg.duration_s / period)):
            t = seg.t_s + k * period
            if t < seg.t_s + seg.duration_s - 1e-6:
                setpoints.append(Setpoint(t, seg.vn_m_s, seg.ve_m_s, 0.0, yaw))
    return Sequence(tuple(setpoints), segments, float(data["start_yaw_rad"]), float(data["t_end_s"]))


def _load_truth(path: Path, t0_s: float) -> Trace:
    rows = []
    with gzip.open(path, "rt") as fh:
        for line in fh:
            if '"SIM_STATE"' not in line:
                continue
            m = json.loads(line)
            rows.append((m["_tm"] - t0_s, m["lat_int"], m["lon_int"], m["vn"], m["ve"], m["roll"], m["pitch"],
                         m["yaw"], m["zgyro"]))
    a = np.array(rows, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    lat0, lon0 = a[0, 1], a[0, 2]
    north = (a[:, 1] - lat0) * _M_PER_E7_DEG
    east = (a[:, 2] - lon0) * _M_PER_E7_DEG * math.cos(math.radians(lat0 * 1e-7))
    return Trace(a[:, 0], north, east, a[:, 3], a[:, 4], a[:, 5], a[:, 6], a[:, 7], a[:, 8])


# ---------------------------------------------------------------------- the replay


def replay(
    sequence: Sequence,
    config: VehicleConfig | None = None,
    params: Mapping[str, float] | None = None,
    dt_s: float = 0.005,
    lead_s: float = 2.0,
) -> Trace:
    """Fly the sequence's setpoints through FlightControl + Vehicle (belief = truth, no wind).

    The vehicle starts hovering in GUIDED at 50 m with the SITL flight's heading, ``lead_s`` before
    the first setpoint; each setpoint reaches FlightControl at the first physics step at or after
    its send time, as ``guided_velocity`` (yaw given for type_mask 2503, ignored for 3527). The
    default configuration is the default airframe without the vibration wobble (SITL has none).
    """
    vehicle = Vehicle(config or VehicleConfig(vibration_peak_rad=0.0))
    vehicle.place(0.0, 0.0, sequence.start_yaw_rad)
    s = vehicle.state
    s.on_ground, s.motors_on, s.down_m = False, True, -50.0
    control = FlightControl(ParamTable(overrides=dict(params or {})))
    t = -lead_s
    control.set_mode(CopterMode.GUIDED, _belief(vehicle, t))
    control.arm(_belief(vehicle, t))
    n = math.ceil((sequence.t_end_s + lead_s) / dt_s)
    out = np.empty((n, 9))
    pending = list(sequence.setpoints)
    k = 0
    for i in range(n):
        t = -lead_s + i * dt_s
        while k < len(pending) and pending[k].t_s <= t + 1e-9:
            sp = pending[k]
            control.guided_velocity(t, (sp.vn_m_s, sp.ve_m_s, sp.vd_m_s), sp.yaw_rad, None)
            k += 1
        command = control.step(dt_s, _belief(vehicle, t))
        vehicle.step(dt_s, command)
        pose = vehicle.pose()
        out[i] = (t + dt_s, s.north_m, s.east_m, s.vn_m_s, s.ve_m_s, pose.roll_rad, pose.pitch_rad, s.yaw_rad,
                  s.r_rad_s)
    return Trace(*(out[:, j].copy() for j in range(9)))


def _belief(vehicle: Vehicle, t_s: float) -> Belief:
    s = vehicle.state
    return Belief(t_s, s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s, s.yaw_rad, True, s.on_ground)


# ---------------------------------------------------------------------- metrics


def sequence_metrics(sequence: Sequence, trace: Trace) -> dict[str, dict[str, dict[str, float | None]]]:
    """Every metric of the sequence: velocity steps, yaw steps, turns into travel, the stop after silence."""
    out: dict[str, dict[str, dict[str, float | None]]] = {"velocity_steps": {}, "yaw_steps": {},
                                                          "yaw_into_travel": {}, "silence": {}}
    previous = (0.0, 0.0)
    for seg in sequence.segments:
        command = (seg.vn_m_s, seg.ve_m_s)
        if seg.name in VELOCITY_STEPS:
            axis = 0 if command[0] != previous[0] else 1
            out["velocity_steps"][seg.name] = velocity_step_metrics(trace, seg, axis)
        if seg.name in YAW_STEPS and seg.yaw_rad is not None:
            out["yaw_steps"][seg.name] = yaw_step_metrics(trace, seg)
        if seg.type_mask is not None and seg.type_mask & _IGNORE_YAW:
            turn = travel_turn_metrics(trace, seg)
            if turn is not None:
                out["yaw_into_travel"][seg.name] = turn
        if seg.type_mask is not None:
            previous = command
    silence = [seg for seg in sequence.segments if seg.type_mask is None]
    if silence and sequence.setpoints:
        out["silence"][silence[0].name] = silence_metrics(trace, sequence.setpoints[-1].t_s, silence[0])
    return out


def velocity_step_metrics(trace: Trace, seg: Segment, axis: int) -> dict[str, float | None]:
    """delay (t10), rise 10-90 %, overshoot %, peak |accel|, max tilt of one velocity step."""
    v = trace.vn_m_s if axis == 0 else trace.ve_m_s
    v_cmd = seg.vn_m_s if axis == 0 else seg.ve_m_s
    t = trace.t_s
    before = (t >= seg.t_s - 0.5) & (t < seg.t_s)
    v_before = float(v[before].mean())
    w = (t >= seg.t_s) & (t <= seg.t_s + seg.duration_s)
    tt = t[w] - seg.t_s
    y = (v[w] - v_before) / (v_cmd - v_before)
    t10 = _first_crossing(tt, y, 0.1)
    t90 = _first_crossing(tt, y, 0.9)
    tilt = np.degrees(np.arccos(np.cos(trace.roll_rad[w]) * np.cos(trace.pitch_rad[w])))
    return {
        "axis": float(axis),
        "from_m_s": round(v_before, 3),
        "to_m_s": float(v_cmd),
        "delay_s": t10,
        "rise_s": None if t10 is None or t90 is None else t90 - t10,
        "overshoot_pct": max(0.0, float(y.max()) - 1.0) * 100.0,
        "peak_accel_m_s2": _peak_accel(t, v, seg.t_s, seg.t_s + seg.duration_s),
        "max_tilt_deg": float(tilt.max()),
    }


def yaw_step_metrics(trace: Trace, seg: Segment) -> dict[str, float | None]:
    """t10, t90, overshoot % and peak body yaw rate of a commanded yaw step."""
    assert seg.yaw_rad is not None
    rel, tt, w, yaw_before = _relative_heading(trace, seg)
    step = math.remainder(seg.yaw_rad - yaw_before, 2 * math.pi)
    return _turn_metrics(rel, tt, step, trace.yaw_rate_rad_s[w])


def travel_turn_metrics(trace: Trace, seg: Segment) -> dict[str, float | None] | None:
    """The turn into the direction of travel on a velocity-only segment; None if it did not turn.

    The step is the turn actually made (heading change over the segment, mean of its last 0.5 s,
    not wrapped), so a 180 deg turn counts whichever way round it went.
    """
    rel, tt, w, _ = _relative_heading(trace, seg)
    end = tt >= seg.duration_s - 0.5
    step = float(rel[end].mean())
    if abs(step) < TURN_MIN_RAD:
        return None
    return _turn_metrics(rel, tt, step, trace.yaw_rate_rad_s[w])


def silence_metrics(trace: Trace, t_last_setpoint_s: float, seg: Segment) -> dict[str, float | None]:
    """After the last setpoint: when the speed first drops under 0.1 m/s, and how far it went by then."""
    t = trace.t_s
    w = (t >= t_last_setpoint_s) & (t <= seg.t_s + seg.duration_s)
    speed = np.hypot(trace.vn_m_s[w], trace.ve_m_s[w])
    slow = np.nonzero(speed < STOPPED_M_S)[0]
    if len(slow) == 0:
        return {"stopped_s": None, "travel_m": None}
    i = int(slow[0])
    north, east = trace.north_m[w], trace.east_m[w]
    return {
        "stopped_s": float(t[w][i] - t_last_setpoint_s),
        "travel_m": math.hypot(north[i] - north[0], east[i] - east[0]),
    }


def _relative_heading(trace: Trace, seg: Segment) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    t = trace.t_s
    before = (t >= seg.t_s - 0.5) & (t < seg.t_s)
    yb = trace.yaw_rad[before]
    yaw_before = math.atan2(float(np.sin(yb).mean()), float(np.cos(yb).mean()))
    w = (t >= seg.t_s) & (t <= seg.t_s + seg.duration_s)
    rel = np.unwrap(trace.yaw_rad[w] - yaw_before)
    rel = rel - 2 * math.pi * round(float(rel[0]) / (2 * math.pi))
    return rel, t[w] - seg.t_s, w, yaw_before


def _turn_metrics(rel: np.ndarray, tt: np.ndarray, step_rad: float, rate: np.ndarray) -> dict[str, float | None]:
    y = rel / step_rad
    return {
        "turn_deg": math.degrees(step_rad),
        "t10_s": _first_crossing(tt, y, 0.1),
        "t90_s": _first_crossing(tt, y, 0.9),
        "overshoot_pct": max(0.0, float(y.max()) - 1.0) * 100.0,
        "max_rate_deg_s": math.degrees(float(np.abs(rate).max())),
    }


def _first_crossing(tt: np.ndarray, y: np.ndarray, level: float) -> float | None:
    above = np.nonzero(y >= level)[0]
    return float(tt[above[0]]) if len(above) else None


def _peak_accel(t: np.ndarray, v: np.ndarray, t_start_s: float, t_end_s: float) -> float:
    """max |dv/dt| in [t_start, t_end] on a 50 Hz grid after a 0.2 s moving average."""
    grid = np.arange(t_start_s - 1.0, t_end_s + 1.0, 0.02)
    smooth = np.convolve(np.interp(grid, t, v), np.ones(10) / 10.0, mode="same")
    accel = np.gradient(smooth, 0.02)
    w = (grid >= t_start_s) & (grid <= t_end_s)
    return float(np.abs(accel[w]).max())


# ---------------------------------------------------------------------- acceptance


@dataclass(frozen=True)
class Tolerance:
    """How close the fake must be: relative (fraction of SITL's value) and/or absolute (metric units).

    A metric passes when it is within *either* bound that is set.
    """

    rel: float | None = None
    abs: float | None = None

    def ok(self, sitl: float, fake: float) -> bool:
        err = abs(fake - sitl)
        if self.rel is not None and err <= self.rel * abs(sitl):
            return True
        return self.abs is not None and err <= self.abs


#: The acceptance of GitHub issue 16 (item 2, "Must show"): metric -> tolerance, per group. The
#: overshoot (a few percent) passes within 15 % relative OR 1.5 percentage points absolute.
ACCEPTANCE: dict[str, dict[str, Tolerance]] = {
    "velocity_steps": {
        "delay_s": Tolerance(rel=0.15),
        "rise_s": Tolerance(rel=0.15),
        "overshoot_pct": Tolerance(rel=0.15, abs=1.5),
        "peak_accel_m_s2": Tolerance(rel=0.15),
        "max_tilt_deg": Tolerance(abs=2.0),
    },
    "yaw_into_travel": {
        "t10_s": Tolerance(rel=0.15),
        "t90_s": Tolerance(rel=0.15),
        "max_rate_deg_s": Tolerance(rel=0.15),
    },
    "yaw_steps": {
        "t10_s": Tolerance(rel=0.15),
        "t90_s": Tolerance(rel=0.15),
        "overshoot_pct": Tolerance(rel=0.15, abs=1.5),
        "max_rate_deg_s": Tolerance(rel=0.15),
    },
    "silence": {
        "stopped_s": Tolerance(rel=0.15),
        "travel_m": Tolerance(rel=0.15),
    },
}
#: The velocity steps the acceptance covers (the issue's list; vx+5_pre_silence is reported only).
ACCEPTED_VELOCITY_STEPS = ("vx+5", "vx+10", "stop1", "vy+5", "stop2", "vx-10", "stop3")


@dataclass(frozen=True)
class Check:
    """One metric of one segment: SITL's value, the fake's, and whether it is close enough."""

    group: str
    segment: str
    metric: str
    sitl: float | None
    fake: float | None
    tolerance: Tolerance | None
    accepted: bool

    @property
    def ok(self) -> bool:
        if self.tolerance is None or not self.accepted:
            return True
        if self.sitl is None or self.fake is None:
            return self.sitl is None and self.fake is None
        return self.tolerance.ok(self.sitl, self.fake)

    @property
    def rel_diff(self) -> float | None:
        if self.sitl is None or self.fake is None or self.sitl == 0.0:
            return None
        return (self.fake - self.sitl) / abs(self.sitl)


def compare(sitl: Mapping, fake: Mapping) -> list[Check]:
    """Every metric SITL has, against the fake's (both :func:`sequence_metrics` dicts)."""
    checks = []
    for group, segments in sitl.items():
        for segment, metrics in segments.items():
            accepted = group != "velocity_steps" or segment in ACCEPTED_VELOCITY_STEPS
            for metric, value in metrics.items():
                if metric in ("axis", "to_m_s", "from_m_s", "turn_deg"):
                    continue
                tol = ACCEPTANCE.get(group, {}).get(metric)
                other = fake.get(group, {}).get(segment, {}).get(metric)
                checks.append(Check(group, segment, metric, value, other, tol, accepted and tol is not None))
    return checks
