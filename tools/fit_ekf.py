#!/usr/bin/env python3
"""Replay ArduCopter SITL's own external-navigation flights through the fake autopilot's EKF, and measure
SIM_STATE's transport delay on a real SITL link.

    .venv/bin/python tools/fit_ekf.py [--data /work/shared/data/sitl] [--flights F2 F3 F4] [--no-sim-state]
                                      [--no-gate] [--no-f1]

For the sysid flights F2 (``extnav_truth/``: VISION_POSITION_ESTIMATE = truth, 20 Hz), F3
(``extnav_truth_delayed/``: the same 100 ms late with 0.3 m noise) and F4 (``odometry_velocity/``: ODOMETRY
with velocity, EK3_SRC1_VELXY 6) it rebuilds the true trajectory from
SIM_STATE (obs.jsonl.gz, timed by the ATTITUDE of the same batch on SITL's clock), feeds
:class:`streetnavd.sim.autopilot_ekf.FakeEkf` the accelerometer that trajectory implies (200 Hz) and the
vision messages SITL got (vision.jsonl.gz, at their send times, with their values), and prints the EKF's
position rms against truth and its velocity lag beside SITL's own EKF (LOCAL_POSITION_NED, measured here
the same way, and RESULTS.md's numbers). The gate: samples the fake rejected against the test ratios
SITL logged (dataflash XKF4.SP = sqrt(position test ratio); >= 1 is a rejection).

The fake is replayed twice: with SITL's IMU (no noise, no bias: SIM_ACC*_RND 0, the like-for-like fit)
and with the fake's default IMU errors. Output of the committed version (SITL's IMU; SITL in brackets): F2
0.101 m rms (0.085), vN lag -0.020 s (-0.020); F3 0.412 m (0.418), +0.055 s (+0.055), vE +0.025 (+0.030);
F4 0.098 m (0.138); F3 gate: 0 rejections in both, sqrt test ratio max 0.80 / p99 0.62 (SITL XKF4.SP max
0.82, p99 0.62).

The EKF's tilt error (ATTITUDE roll/pitch - SIM_STATE's, rms in the sequence window, where the sysid
flights lean to 30 deg): F2 0.03 / 0.05 deg (SITL 0.06 / 0.05), F3 0.16 / 0.27 (0.19 / 0.30), F4 0.03 / 0.06
(0.07 / 0.08). And the point of it, the streetnavd flight f1 (``--no-f1`` skips it): the daemon's own
VISION_POSITION_ESTIMATE messages from ``f1-shipped/mavlink.tlog.gz`` (at their send times, with the posErr
their covariance gives) replayed open loop through the fake EKF driven by SIM_STATE's motion (timed like
the truth below): its tilt error in flight is 1.32 / 1.27 deg rms roll / pitch against SITL's own ATTITUDE
error of 1.22 / 1.07 deg (+9 / +19 %), correlated with it at 0.96 / 0.95; its position 5.26 m rms above
90 m (SITL's EKF 5.11 m), innovations 2.14 / 2.21 m rms (SITL 2.16 / 2.20). (Before the fake learnt the
x/y gyro bias as EKF3 does, session 21: 0.98 / 0.90 deg, correlated at 0.89 / 0.87; F3 0.15 / 0.21.) Its ground
alignment beside SITL's (dataflash XKV1: gyro bias and tilt variances), 0.2 / 4 / 9 / 14 / 18 s after
external navigation starts and in flight: x/y gyro bias sd 2.50 / 1.35 / 0.17 / 0.06 / 0.04, flight 0.033
deg/s (SITL 2.47 / 1.43 / 0.23 / 0.07 / 0.04, flight 0.035); tilt sd 5.7 / 3.5 / 0.85 / 0.40 / 0.32, flight 0.30
deg (SITL 3.4 / 3.3 / 1.0 / 0.44 / 0.33, flight 0.31). SITL arms 18.4 s after external navigation starts.

Then (``--no-sim-state`` skips it) the streetnavd flight ``f1-shipped/mavlink.tlog.gz`` (the daemon's
received messages with receive times): ATTITUDE is stamped by time_boot_ms; the drift-corrected lower
envelope of (receive - time_boot) is the least-delayed mapping; SIM_STATE's yaw, body rates and roll/pitch
are matched against ATTITUDE's in 5 s windows for the shift that explains them: SIM_STATE's receive delay
against that mapping. ATTITUDE's own latency over the same mapping, and the clean sysid observer log, say
how much of it is SIM_STATE's own (about 1 ms) and how much the daemon's read loop (17 ms).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import shutil
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from streetnavd.sim.autopilot_ekf import EkfConfig, EkfTuning, FakeEkf, GeoOrigin
from streetnavd.sim.autopilot_params import EK3_SRC_COMPASS, EK3_SRC_EXTNAV

#: ArduPilot's flat-earth scaling (m per 1e-7 deg of latitude).
LOCATION_SCALING_M = 0.011131884502145034
FLIGHTS = {"F2": "extnav_truth", "F3": "extnav_truth_delayed", "F4": "odometry_velocity"}
#: RESULTS.md, "Estimator vs truth": pos H rms (m), EKF vN / vE lag (s, min-RMS).
SITL_RESULTS = {"F2": (0.085, -0.02, -0.02), "F3": (0.418, 0.055, 0.03), "F4": (0.138, -0.035, -0.035)}
PHYSICS_DT_S = 0.005


# ============================================================== loading


def wrap_rad(x: np.ndarray) -> np.ndarray:
    return np.remainder(np.asarray(x) + np.pi, 2.0 * np.pi) - np.pi


def _jsonl(path: Path):
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        for line in f:
            yield json.loads(line)


def least_delayed_mapping(boot_s: np.ndarray, recv_s: np.ndarray, window_s: float = 10.0) -> np.ndarray:
    """(slope, intercept) of recv = boot + polyval: the drift-corrected lower envelope of recv - boot."""
    off = recv_s - boot_s
    pts = []
    for a in np.arange(boot_s.min(), boot_s.max(), window_s):
        sel = (boot_s >= a) & (boot_s < a + window_s)
        if sel.sum() > 20:
            pts.append((boot_s[sel].mean(), off[sel].min()))
    pts = np.array(pts)
    p = np.polyfit(pts[:, 0], pts[:, 1], 1)
    p[1] += np.min(off - np.polyval(p, boot_s))
    return p


@dataclass
class Flight:
    name: str
    t_s: np.ndarray  # truth times (host monotonic, least-delayed mapping of SITL's clock)
    pos_ned_m: np.ndarray  # (n, 3)
    vel_ned_m_s: np.ndarray  # (n, 3)
    yaw_rad: np.ndarray  # unwrapped
    roll_rad: np.ndarray  # SIM_STATE's
    pitch_rad: np.ndarray
    #: ATTITUDE - SIM_STATE (roll, pitch) of the same batch (n, 2): SITL's EKF attitude error.
    sitl_att_err_rad: np.ndarray
    ekf_t_s: np.ndarray  # LOCAL_POSITION_NED, same timeline
    ekf_pos_m: np.ndarray  # (m, 2)
    ekf_vel_m_s: np.ndarray  # (m, 2)
    vision: list[dict]
    window_s: tuple[float, float]
    params: dict[str, float]


def load_flight(root: Path, name: str) -> Flight:
    folder = root / "sysid" / FLIGHTS[name]
    origin = None
    last_att = None
    truth, ekf, att_pairs = [], [], []
    for d in _jsonl(folder / "obs.jsonl.gz"):
        kind = d["mavpackettype"]
        if kind == "ATTITUDE":
            last_att = (d["time_boot_ms"] / 1000.0, d["_tm"], d["roll"], d["pitch"])
            att_pairs.append(last_att[:2])
        elif kind == "GPS_GLOBAL_ORIGIN" and origin is None:
            origin = (d["latitude"], d["longitude"])
        elif kind == "SIM_STATE" and last_att is not None and d["_tm"] - last_att[1] < 0.005:
            truth.append((last_att[0], d["lat_int"], d["lon_int"], d["alt"], d["vn"], d["ve"], d["vd"],
                          d["yaw"], d["roll"], d["pitch"], last_att[2], last_att[3]))
        elif kind == "LOCAL_POSITION_NED":
            ekf.append((d["time_boot_ms"] / 1000.0, d["x"], d["y"], d["vx"], d["vy"]))
    assert origin is not None, "no GPS_GLOBAL_ORIGIN in obs.jsonl.gz"
    att = np.array(att_pairs)
    p = least_delayed_mapping(att[:, 0], att[:, 1])
    tr = np.array(truth, dtype=float)
    tr = tr[np.concatenate(([True], np.diff(tr[:, 0]) > 0))]
    scale_e = LOCATION_SCALING_M * math.cos(math.radians(origin[0] * 1e-7))
    north = (tr[:, 1] - origin[0]) * LOCATION_SCALING_M
    east = (tr[:, 2] - origin[1]) * scale_e
    down = -(tr[:, 3] - 120.0)
    ek = np.array(ekf, dtype=float)
    segments = list(_jsonl(folder / "segments.jsonl"))
    window = (segments[0]["tm"], next(s["tm"] for s in segments if s["seg"] == "END"))
    params = {d["name"]: d["value"] for d in _jsonl(folder / "params.jsonl.gz")}
    return Flight(
        name=name,
        t_s=tr[:, 0] + np.polyval(p, tr[:, 0]),
        pos_ned_m=np.column_stack([north, east, down]),
        vel_ned_m_s=tr[:, 4:7],
        yaw_rad=np.unwrap(tr[:, 7]),
        roll_rad=tr[:, 8],
        pitch_rad=tr[:, 9],
        sitl_att_err_rad=wrap_rad(tr[:, 10:12] - tr[:, 8:10]),
        ekf_t_s=ek[:, 0] + np.polyval(p, ek[:, 0]),
        ekf_pos_m=ek[:, 1:3],
        ekf_vel_m_s=ek[:, 3:5],
        vision=list(_jsonl(folder / "vision.jsonl.gz")),
        window_s=window,
        params=params,
    )


# ============================================================== replay


@dataclass
class Replay:
    t_s: np.ndarray
    pos_m: np.ndarray  # (n, 2) reported position
    vel_m_s: np.ndarray  # (n, 2) reported velocity
    att_err_rad: np.ndarray  # (n, 2) reported roll, pitch - truth (the EKF's tilt error as ATTITUDE shows it)
    ekf: FakeEkf


#: Above the ground level of the log's start by this much, the vehicle is flying (EKF3's onGround off).
IN_AIR_M = 0.5


def run_ekf(config: EkfConfig, tuning: EkfTuning, truth_t_s: np.ndarray, pos_ned_m: np.ndarray,
            vel_ned_m_s: np.ndarray, yaw_rad: np.ndarray, pitch_rad: np.ndarray, messages: list[tuple],
            seed: int = 0, on_step=None) -> Replay:
    """The fake EKF driven by a true motion (200 Hz accelerometer and gyro from the truth's velocity and yaw,
    no feedback into the motion; on the ground below IN_AIR_M) and fed ``messages``: (receive time,
    (x, y, z), reset_counter, VISO_TYPE, posErr or None, yaw or None, velocity NED or None), sorted by time."""
    ekf = FakeEkf(config, np.random.default_rng(seed), tuning)
    ekf.set_origin(GeoOrigin(56.469, 84.948, 120.0))
    msg_t = np.array([m[0] for m in messages])
    t0 = max(truth_t_s[0], msg_t[0]) + 0.05
    grid = np.arange(t0, truth_t_s[-1], PHYSICS_DT_S)
    vel = np.column_stack([np.interp(grid, truth_t_s, vel_ned_m_s[:, k]) for k in range(3)])
    acc = np.vstack([np.zeros((1, 3)), np.diff(vel, axis=0) / PHYSICS_DT_S])
    yaw = np.interp(grid, truth_t_s, yaw_rad)
    pitch = np.interp(grid, truth_t_s, pitch_rad)
    rate = np.concatenate(([0.0], np.diff(yaw) / PHYSICS_DT_S))
    on_ground = -np.interp(grid, truth_t_s, pos_ned_m[:, 2]) < -pos_ned_m[0, 2] + IN_AIR_M
    j = int(np.searchsorted(msg_t, grid[0]))
    out_p, out_v, out_a = [], [], []
    for i, t in enumerate(grid):
        ekf.predict(PHYSICS_DT_S, tuple(vel[i]), float(t), 0.0, accel_ned_m_s2=tuple(acc[i]),
                    gyro_yaw_rate_rad_s=float(rate[i]), true_yaw_rad=float(yaw[i]), compass_yaw_rad=float(yaw[i]),
                    on_ground=bool(on_ground[i]))
        while j < len(messages) and msg_t[j] <= t:
            _, xyz, reset_counter, viso_type, pos_err, yaw_m, vel_m = messages[j]
            ekf.fuse_external(float(t), xyz, reset_counter, viso_type, pos_err, yaw_m, None)
            if vel_m is not None and tuning.velxy_source == EK3_SRC_EXTNAV:
                ekf.fuse_external_velocity(float(t), vel_m)
            j += 1
        if on_step is not None:
            on_step(float(t), ekf)
        out_p.append(ekf.position_ned_m())
        vn, ve, _ = ekf.velocity_ned_m_s()
        out_v.append((vn, ve))
        out_a.append(ekf.attitude_error_rad(float(pitch[i]), float(yaw[i])))
    return Replay(grid, np.array(out_p), np.array(out_v), np.array(out_a), ekf)


def replay(f: Flight, config: EkfConfig, seed: int = 0, viso_delay_s: float | None = None,
           link_latency_s: float = 0.0) -> Replay:
    """The fake EKF on a sysid flight's accelerometer and vision messages."""
    p = f.params
    tuning = EkfTuning(
        viso_delay_s=(p.get("VISO_DELAY_MS", 10.0) / 1000.0) if viso_delay_s is None else viso_delay_s,
        viso_pos_noise_m=p.get("VISO_POS_M_NSE", 0.2),
        viso_yaw_noise_rad=p.get("VISO_YAW_M_NSE", 0.2),
        viso_vel_noise_m_s=p.get("VISO_VEL_M_NSE", 0.1),
        posxy_source=EK3_SRC_EXTNAV,
        velxy_source=int(p.get("EK3_SRC1_VELXY", 0)),
        yaw_source=int(p.get("EK3_SRC1_YAW", EK3_SRC_COMPASS)),
    )
    config = replace(config, pos_i_gate=p.get("EK3_POS_I_GATE", config.pos_i_gate),
                     acc_p_nse_m_s2=p.get("EK3_ACC_P_NSE", config.acc_p_nse_m_s2),
                     gyro_p_nse_rad_s=p.get("EK3_GYRO_P_NSE", config.gyro_p_nse_rad_s),
                     tau_output_s=p.get("EK3_TAU_OUTPUT", 25) / 100.0)
    vis = [v for v in f.vision if v.get("msg", "VISION_POSITION_ESTIMATE") in ("VISION_POSITION_ESTIMATE", "ODOMETRY")]
    messages = [(v["tm"] + link_latency_s, (v["x"], v["y"], v["z"]), 0, 1, None, v.get("yaw"),
                 (v["vn"], v["ve"], v["vd"]) if "vn" in v else None) for v in vis]
    return run_ekf(config, tuning, f.t_s, f.pos_ned_m, f.vel_ned_m_s, f.yaw_rad, f.pitch_rad, messages, seed)


# ============================================================== metrics


def position_rms_m(f: Flight, t: np.ndarray, pos: np.ndarray) -> float:
    sel = (t >= f.window_s[0]) & (t <= f.window_s[1])
    dn = pos[sel, 0] - np.interp(t[sel], f.t_s, f.pos_ned_m[:, 0])
    de = pos[sel, 1] - np.interp(t[sel], f.t_s, f.pos_ned_m[:, 1])
    return float(np.sqrt(np.mean(dn**2 + de**2)))


def velocity_lag_s(f: Flight, t: np.ndarray, vel: np.ndarray, axis: int) -> float:
    """The shift L (5 ms steps) minimising rms(v_est(t) - v_truth(t - L)); L > 0: the estimate lags."""
    sel = (t >= f.window_s[0]) & (t <= f.window_s[1])
    lags = np.arange(-0.2, 0.3001, 0.005)
    costs = [np.mean((vel[sel, axis] - np.interp(t[sel] - lag, f.t_s, f.vel_ned_m_s[:, axis])) ** 2) for lag in lags]
    return float(lags[int(np.argmin(costs))])


def sitl_gate(root: Path, name: str) -> tuple[int, int, float] | None:
    """(XKF4 samples with SP >= 1, samples, max SP) on core 0 of SITL's dataflash, None without pymavlink."""
    try:
        from pymavlink import mavutil
    except ImportError:
        return None
    src = root / "sysid" / FLIGHTS[name] / "dataflash.BIN.gz"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "df.BIN"
        with gzip.open(src, "rb") as fin, open(path, "wb") as fout:
            shutil.copyfileobj(fin, fout)
        m = mavutil.mavlink_connection(str(path))
        sp = []
        while True:
            msg = m.recv_match(type="XKF4")
            if msg is None:
                break
            if msg.C == 0:
                sp.append(msg.SP)
    sp = np.array(sp)
    return int((sp >= 1.0).sum()), len(sp), float(sp.max())


# ============================================================== SIM_STATE delay


def read_tlog(tlog_gz: Path) -> tuple[np.ndarray, np.ndarray]:
    """ATTITUDE (recv, boot, roll, pitch, yaw, rates) and SIM_STATE (recv, roll, pitch, yaw, rates) from a tlog."""
    from pymavlink import mavutil

    att, sim = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.tlog"
        with gzip.open(tlog_gz, "rb") as fin, open(path, "wb") as fout:
            shutil.copyfileobj(fin, fout)
        m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = m.recv_match(type=["ATTITUDE", "SIM_STATE"])
            if msg is None:
                break
            if msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "ATTITUDE":
                att.append((msg._timestamp, msg.time_boot_ms / 1000.0, msg.roll, msg.pitch, msg.yaw,
                            msg.rollspeed, msg.pitchspeed, msg.yawspeed))
            else:
                sim.append((msg._timestamp, msg.roll, msg.pitch, msg.yaw, msg.xgyro, msg.ygyro, msg.zgyro))
    return np.array(att), np.array(sim)


def read_obs(obs_gz: Path) -> tuple[np.ndarray, np.ndarray]:
    """The same from a sysid observer log (obs.jsonl.gz, receive time ``_tm``)."""
    att, sim = [], []
    for d in _jsonl(obs_gz):
        if d["mavpackettype"] == "ATTITUDE":
            att.append((d["_tm"], d["time_boot_ms"] / 1000.0, d["roll"], d["pitch"], d["yaw"], d["rollspeed"],
                        d["pitchspeed"], d["yawspeed"]))
        elif d["mavpackettype"] == "SIM_STATE":
            sim.append((d["_tm"], d["roll"], d["pitch"], d["yaw"], d["xgyro"], d["ygyro"], d["zgyro"]))
    return np.array(att), np.array(sim)


def sim_state_delay(att: np.ndarray, sim: np.ndarray) -> dict[str, float]:
    """SIM_STATE's receive delay against the least-delayed ATTITUDE mapping: for 5 s windows, the shift d
    such that SIM_STATE received at r matches ATTITUDE at time_boot = mapping^-1(r) - d, from yaw (window
    offset removed), body rates and roll/pitch. Also ATTITUDE's own receive latency over that mapping."""
    boot = att[:, 1]
    p = least_delayed_mapping(boot, att[:, 0])
    att_latency = att[:, 0] - boot - np.polyval(p, boot)
    raw_latency = att[:, 0] - boot - np.min(att[:, 0] - boot)
    b0 = sim[:, 0] - p[1]
    for _ in range(4):
        b0 = sim[:, 0] - np.polyval(p, b0)
    shifts = np.arange(-0.1, 0.3, 0.002)
    att_yaw = np.unwrap(att[:, 4])

    def windows(columns, min_spread: float) -> np.ndarray:
        found = []
        for a in np.arange(b0.min(), b0.max(), 5.0):
            idx = np.where((b0 >= a) & (b0 < a + 5.0))[0]
            if len(idx) < 100:
                continue
            spread = sum(np.std(np.diff(np.unwrap(sim[idx, ks])) if ks == 3 else sim[idx, ks]) for ks, _ in columns)
            if spread < min_spread:
                continue
            costs = []
            for d in shifts:
                e = 0.0
                for ks, ka in columns:
                    ref = att_yaw if ka == 4 else att[:, ka]
                    r = sim[idx, ks] - np.interp(b0[idx] - d, boot, ref)
                    if ka == 4:
                        r = (r + np.pi) % (2 * np.pi) - np.pi
                    e += np.mean((r - r.mean()) ** 2)
                costs.append(e)
            k = int(np.argmin(costs))
            if 0 < k < len(shifts) - 1:
                found.append(shifts[k])
        return np.array(found)

    out = {"attitude_latency_p50_s": float(np.median(att_latency)),
           "attitude_latency_p95_s": float(np.percentile(att_latency, 95)),
           "attitude_latency_no_drift_correction_p50_s": float(np.median(raw_latency)),
           "clock_drift_ppm": float(p[0] * 1e6)}
    for name, cols, spread in (("yaw", ((3, 4),), math.radians(0.3)), ("rates", ((4, 5), (5, 6)), math.radians(3.0)),
                               ("roll_pitch", ((1, 2), (2, 3)), math.radians(1.0))):
        w = windows(cols, spread)
        out[f"{name}_windows"] = len(w)
        for q in (5, 25, 50, 75, 95):
            out[f"{name}_p{q}_s"] = float(np.percentile(w, q)) if len(w) else math.nan
    return out


def _ms(x: float) -> str:
    return f"{x * 1e3:.0f}"


def print_sim_state_delay(root: Path) -> None:
    f1 = sim_state_delay(*read_tlog(root / "f1-shipped" / "mavlink.tlog.gz"))
    cal = sim_state_delay(*read_obs(root / "sysid" / "extnav_truth" / "obs.jsonl.gz"))
    # ATTITUDE's rates (filtered gyro) lag its angles; on the clean sysid flight roll/pitch give the content.
    rate_lag_s = cal["roll_pitch_p50_s"] - cal["rates_p50_s"]
    print("\nSIM_STATE's receive delay against the least-delayed ATTITUDE mapping (drift-corrected lower envelope of "
          "receive - time_boot_ms):")
    print(f"  f1-shipped (daemon tlog): clock drift {f1['clock_drift_ppm']:.0f} ppm; ATTITUDE's own latency p50 "
          f"{_ms(f1['attitude_latency_p50_s'])} ms, p95 {_ms(f1['attitude_latency_p95_s'])} ms (p50 "
          f"{_ms(f1['attitude_latency_no_drift_correction_p50_s'])} ms without drift correction)")
    print(f"    yaw ({f1['yaw_windows']} windows of 5 s): median {_ms(f1['yaw_p50_s'])} ms, "
          f"IQR {_ms(f1['yaw_p25_s'])}..{_ms(f1['yaw_p75_s'])}, "
          f"p5..p95 {_ms(f1['yaw_p5_s'])}..{_ms(f1['yaw_p95_s'])} ms")
    print(f"    body rates ({f1['rates_windows']} windows): median {_ms(f1['rates_p50_s'])} ms + {_ms(rate_lag_s)} ms "
          f"(ATTITUDE's rates lag its angles, sysid F2) = {_ms(f1['rates_p50_s'] + rate_lag_s)} ms, IQR "
          f"{_ms(f1['rates_p25_s'] + rate_lag_s)}..{_ms(f1['rates_p75_s'] + rate_lag_s)}")
    print(f"    roll/pitch: median {_ms(f1['roll_pitch_p50_s'])} ms, IQR {_ms(f1['roll_pitch_p25_s'])}.."
          f"{_ms(f1['roll_pitch_p75_s'])} (biased: f1's EKF attitude error follows the manoeuvres)")
    content = 0.5 * (f1["yaw_p50_s"] + f1["rates_p50_s"] + rate_lag_s) - f1["attitude_latency_p50_s"]
    print(f"    => older than the ATTITUDE of its batch by ~{_ms(content)} ms; the rest is the daemon's read latency")
    print(f"  sysid F2 (observer): ATTITUDE latency p50 {_ms(cal['attitude_latency_p50_s'])} ms; SIM_STATE roll/pitch "
          f"median {_ms(cal['roll_pitch_p50_s'])} ms "
          f"(IQR {_ms(cal['roll_pitch_p25_s'])}..{_ms(cal['roll_pitch_p75_s'])}) => "
          f"~{_ms(cal['roll_pitch_p50_s'] - cal['attitude_latency_p50_s'])} ms older than its ATTITUDE")


# ============================================================== main


def fake_gate_sqrt_ratio(ekf: FakeEkf, f: Flight) -> tuple[float, float]:
    """(max, p99) of sqrt(position test ratio) in the sequence window: XKF4.SP's counterpart."""
    r = np.array([math.sqrt(x[3]) for x in ekf.pos_innovations if f.window_s[0] <= x[0] <= f.window_s[1]])
    return float(r.max()), float(np.percentile(r, 99))


def velocity_rms_m_s(f: Flight, t: np.ndarray, vel: np.ndarray) -> tuple[float, float]:
    sel = (t >= f.window_s[0]) & (t <= f.window_s[1])
    return tuple(float(np.sqrt(np.mean((vel[sel, k] - np.interp(t[sel], f.t_s, f.vel_ned_m_s[:, k])) ** 2)))
                 for k in (0, 1))


# ============================================================== attitude (tilt) error


def rms_deg(x: np.ndarray) -> tuple[float, float]:
    """Per column rms of (n, 2) radians, in degrees."""
    return tuple(float(math.degrees(math.sqrt(np.mean(x[:, k] ** 2)))) for k in (0, 1))


def window_attitude_rms_deg(f: Flight, t: np.ndarray, att_err: np.ndarray) -> tuple[float, float]:
    sel = (t >= f.window_s[0]) & (t <= f.window_s[1])
    return rms_deg(att_err[sel])


@dataclass
class TlogFlight:
    """A streetnavd flight's tlog: the truth (SIM_STATE, timed by its batch's ATTITUDE on the least-delayed
    mapping of SITL's clock, i.e. host UNIX time), SITL's EKF attitude error and the estimates the daemon
    sent (VISION_POSITION_ESTIMATE at the tlog's send times, same clock)."""

    t_s: np.ndarray
    pos_ned_m: np.ndarray  # (n, 3)
    vel_ned_m_s: np.ndarray  # (n, 3)
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray  # unwrapped
    sitl_att_err_rad: np.ndarray  # (n, 2) ATTITUDE - SIM_STATE, same batch
    ekf_t_s: np.ndarray  # LOCAL_POSITION_NED
    ekf_pos_m: np.ndarray  # (m, 2)
    messages: list[tuple]  # run_ekf's message tuples


#: f1-shipped's EKF parameters (dataflash PARM, docs/sitl-forensics.md section 3): VISO_TYPE 1, VISO_DELAY_MS 10,
#: VISO_POS_M_NSE 0.2, EK3_SRC1_POSXY 6, VELXY 0, YAW 1; the EK3 noises at their defaults.
F1_TUNING = EkfTuning(viso_delay_s=0.010, viso_pos_noise_m=0.2, posxy_source=EK3_SRC_EXTNAV, velxy_source=0,
                      yaw_source=EK3_SRC_COMPASS)
F1_VISO_TYPE = 1
#: SITL's ATTITUDE - SIM_STATE on f1 in flight (docs/sitl-forensics.md: 1.23 / 1.07 deg rms).
F1_IN_FLIGHT_M = 5.0


def load_tlog_flight(tlog_gz: Path, origin: tuple[float, float, float] = (56.469, 84.948, 120.0)) -> TlogFlight:
    import pymap3d
    from pymavlink import mavutil

    from streetnavd.sim.autopilot_ekf import ardupilot_pose_errors

    att, sim, vpe, lpn = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.tlog"
        with gzip.open(tlog_gz, "rb") as fin, open(path, "wb") as fout:
            shutil.copyfileobj(fin, fout)
        m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        while True:
            msg = m.recv_match(type=["ATTITUDE", "SIM_STATE", "VISION_POSITION_ESTIMATE", "LOCAL_POSITION_NED"])
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "VISION_POSITION_ESTIMATE":
                pos_err, _ = ardupilot_pose_errors(list(msg.covariance))
                vpe.append((msg._timestamp, (msg.x, msg.y, msg.z), int(msg.reset_counter), F1_VISO_TYPE,
                            pos_err or None, None, None))
            elif msg.get_srcComponent() != 1:
                continue
            elif kind == "ATTITUDE":
                att.append((msg._timestamp, msg.time_boot_ms / 1000.0, msg.roll, msg.pitch))
            elif kind == "SIM_STATE":
                sim.append((msg._timestamp, msg.roll, msg.pitch, msg.yaw, msg.lat_int * 1e-7, msg.lon_int * 1e-7,
                            msg.alt, msg.vn, msg.ve, msg.vd))
            else:
                lpn.append((msg.time_boot_ms / 1000.0, msg.x, msg.y))
        m.close()
    a, s = np.array(att), np.array(sim)
    mapping = least_delayed_mapping(a[:, 1], a[:, 0])
    batch = np.searchsorted(a[:, 0], s[:, 0], side="right") - 1
    keep = batch >= 0
    s, batch = s[keep], batch[keep]
    boot = a[batch, 1]
    keep = np.concatenate(([True], np.diff(boot) > 0))
    s, batch, boot = s[keep], batch[keep], boot[keep]
    n, e, d = pymap3d.geodetic2ned(s[:, 4], s[:, 5], s[:, 6], *origin)
    lp = np.array(lpn)
    return TlogFlight(
        t_s=boot + np.polyval(mapping, boot),
        pos_ned_m=np.column_stack([n, e, d]),
        vel_ned_m_s=s[:, 7:10],
        roll_rad=s[:, 1],
        pitch_rad=s[:, 2],
        yaw_rad=np.unwrap(s[:, 3]),
        sitl_att_err_rad=wrap_rad(a[batch, 2:4] - s[:, 1:3]),
        ekf_t_s=lp[:, 0] + np.polyval(mapping, lp[:, 0]),
        ekf_pos_m=lp[:, 1:3],
        messages=sorted(vpe, key=lambda x: x[0]),
    )


#: Seconds after external navigation starts at which the ground alignment is compared (f1 arms at +18.4 s).
ALIGNMENT_AT_S = (0.2, 4.0, 9.0, 14.0, 18.0)


def sitl_alignment(dataflash_gz: Path) -> dict[str, list[float]] | None:
    """SITL f1's EKF3 (lane 0) on the ground and in flight: the x/y gyro bias sd (deg/s, XKV1 V10 is the
    delta-angle bias variance per EKF step of 12 ms) and the tilt sd (deg, twice the quaternion sd of V01)
    at ALIGNMENT_AT_S after "is using external nav data", and their medians from 30 s after arming on."""
    from pymavlink import mavutil

    if not dataflash_gz.is_file():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.BIN"
        with gzip.open(dataflash_gz, "rb") as fin, open(path, "wb") as fout:
            shutil.copyfileobj(fin, fout)
        m = mavutil.mavlink_connection(str(path))
        t_ext = t_arm = None
        rows = []
        while True:
            msg = m.recv_match(type=["XKV1", "MSG", "ARM"])
            if msg is None:
                break
            d = msg.to_dict()
            t = d["TimeUS"] / 1e6
            if msg.get_type() == "MSG":
                if t_ext is None and "IMU0 is using external nav" in d["Message"]:
                    t_ext = t
            elif msg.get_type() == "ARM":
                if t_arm is None and d["ArmState"]:
                    t_arm = t
            elif d["C"] == 0:
                rows.append((t, math.degrees(math.sqrt(d["V10"]) / 0.012), math.degrees(2 * math.sqrt(d["V01"]))))
        m.close()
    if t_ext is None or t_arm is None or not rows:
        return None
    a = np.array(rows)
    at = [float(np.interp(t_ext + dt, a[:, 0], a[:, k])) for k in (1, 2) for dt in ALIGNMENT_AT_S]
    fly = a[:, 0] > t_arm + 30.0
    n = len(ALIGNMENT_AT_S)
    return {"gyro_bias_sd": at[:n], "tilt_sd": at[n:], "flight": [float(np.median(a[fly, 1])),
                                                                  float(np.median(a[fly, 2]))],
            "arm_after_ext_s": t_arm - t_ext}


def fake_alignment(fl: TlogFlight, config: EkfConfig) -> dict[str, list[float]]:
    """The same figures for the fake EKF on the f1 replay (time from its first external position)."""
    samples: list[tuple[float, float, float]] = []

    def probe(t: float, ekf: FakeEkf) -> None:
        if ekf.has_position:
            samples.append((t, math.degrees(ekf.xy_gyro_bias_sd_rad_s), math.degrees(ekf.tilt_sd_rad)))

    run_ekf(config, F1_TUNING, fl.t_s, fl.pos_ned_m, fl.vel_ned_m_s, fl.yaw_rad, fl.pitch_rad, fl.messages,
            on_step=probe)
    a = np.array(samples)
    t0 = a[0, 0]
    at = [float(np.interp(t0 + dt, a[:, 0], a[:, k])) for k in (1, 2) for dt in ALIGNMENT_AT_S]
    h = -np.interp(a[:, 0], fl.t_s, fl.pos_ned_m[:, 2])
    fly = h > 90.0
    n = len(ALIGNMENT_AT_S)
    return {"gyro_bias_sd": at[:n], "tilt_sd": at[n:], "flight": [float(np.median(a[fly, 1])),
                                                                  float(np.median(a[fly, 2]))]}


def print_f1_alignment(root: Path, fl: TlogFlight) -> None:
    sitl = sitl_alignment(root / "f1-shipped" / "dataflash.BIN.gz")
    fake = fake_alignment(fl, EkfConfig())
    times = " / ".join(f"+{t:g}" for t in ALIGNMENT_AT_S)
    print(f"  ground alignment, s after external navigation starts ({times}) and in flight (median):")
    for key, label in (("gyro_bias_sd", "x/y gyro bias sd (deg/s)"), ("tilt_sd", "tilt sd (deg)")):
        f = " / ".join(f"{v:.3f}" for v in fake[key])
        line = f"    {label}: fake {f}; flight {fake['flight'][0 if key == 'gyro_bias_sd' else 1]:.3f}"
        if sitl is not None:
            s = " / ".join(f"{v:.3f}" for v in sitl[key])
            line += f"  | SITL (XKV1) {s}; flight {sitl['flight'][0 if key == 'gyro_bias_sd' else 1]:.3f}"
        print(line)
    if sitl is not None:
        print(f"    SITL armed {sitl['arm_after_ext_s']:.1f} s after external navigation started")


def f1_replay(fl: TlogFlight, config: EkfConfig, tuning: EkfTuning = F1_TUNING) -> dict[str, float]:
    """The daemon's estimates of f1 through the fake EKF on the true motion, open loop: its attitude error in
    flight beside SITL's own, and the position error and innovations beside SITL's EKF."""
    r = run_ekf(config, tuning, fl.t_s, fl.pos_ned_m, fl.vel_ned_m_s, fl.yaw_rad, fl.pitch_rad, fl.messages)
    h = -np.interp(r.t_s, fl.t_s, fl.pos_ned_m[:, 2])
    fly = h > F1_IN_FLIGHT_M
    fake = rms_deg(r.att_err_rad[fly])
    sitl_fly = -fl.pos_ned_m[:, 2] > F1_IN_FLIGHT_M
    sitl = rms_deg(fl.sitl_att_err_rad[sitl_fly])
    # Correlation of the two error series (same instants: the fake's at SITL's samples).
    fake_at = np.column_stack([np.interp(fl.t_s, r.t_s, r.att_err_rad[:, k]) for k in (0, 1)])
    both = sitl_fly & (fl.t_s >= r.t_s[0])
    corr = [float(np.corrcoef(fake_at[both, k], fl.sitl_att_err_rad[both, k])[0, 1]) for k in (0, 1)]
    high = h > 90.0
    err = r.pos_m - np.column_stack([np.interp(r.t_s, fl.t_s, fl.pos_ned_m[:, k]) for k in (0, 1)])
    sitl_high = -np.interp(fl.ekf_t_s, fl.t_s, fl.pos_ned_m[:, 2]) > 90.0
    sitl_err = fl.ekf_pos_m - np.column_stack([np.interp(fl.ekf_t_s, fl.t_s, fl.pos_ned_m[:, k]) for k in (0, 1)])
    inn = np.array([(x[1], x[2]) for x in r.ekf.pos_innovations
                    if -np.interp(x[0], fl.t_s, fl.pos_ned_m[:, 2]) > 90.0])
    return {"fake_roll_deg": fake[0], "fake_pitch_deg": fake[1], "sitl_roll_deg": sitl[0], "sitl_pitch_deg": sitl[1],
            "corr_roll": corr[0], "corr_pitch": corr[1],
            "fake_pos_rms_m": float(np.sqrt(np.mean(np.sum(err[high] ** 2, axis=1)))),
            "sitl_pos_rms_m": float(np.sqrt(np.mean(np.sum(sitl_err[sitl_high] ** 2, axis=1)))),
            "fake_innovation_rms_n_m": float(np.sqrt(np.mean(inn[:, 0] ** 2))),
            "fake_innovation_rms_e_m": float(np.sqrt(np.mean(inn[:, 1] ** 2))),
            "rejected": r.ekf.pos_rejected, "fused": r.ekf.pos_fused}


def print_f1_replay(root: Path, configs: list[tuple[str, EkfConfig]]) -> None:
    fl = load_tlog_flight(root / "f1-shipped" / "mavlink.tlog.gz")
    print(f"\nf1-shipped: the daemon's {len(fl.messages)} VISION_POSITION_ESTIMATE (tlog send times) through the "
          f"fake EKF on SIM_STATE's motion, open loop; attitude error in flight (> {F1_IN_FLIGHT_M:.0f} m), "
          "ATTITUDE - truth:")
    for label, cfg in configs:
        o = f1_replay(fl, cfg)
        print(f"  {label}: roll / pitch rms {o['fake_roll_deg']:.2f} / {o['fake_pitch_deg']:.2f} deg; SITL "
              f"{o['sitl_roll_deg']:.2f} / {o['sitl_pitch_deg']:.2f} (fake vs SITL "
              f"{100 * (o['fake_roll_deg'] / o['sitl_roll_deg'] - 1):+.0f} / "
              f"{100 * (o['fake_pitch_deg'] / o['sitl_pitch_deg'] - 1):+.0f} %); correlation with SITL's "
              f"{o['corr_roll']:.2f} / {o['corr_pitch']:.2f}")
        print(f"    EKF position rms above 90 m: fake {o['fake_pos_rms_m']:.2f} m, SITL {o['sitl_pos_rms_m']:.2f} m; "
              f"fake innovations rms N/E {o['fake_innovation_rms_n_m']:.2f} / {o['fake_innovation_rms_e_m']:.2f} m "
              f"(SITL 2.16 / 2.20); rejected {o['rejected']} of {o['rejected'] + o['fused']}")
    print_f1_alignment(root, fl)


# ============================================================== main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("/work/shared/data/sitl"))
    ap.add_argument("--flights", nargs="*", default=["F2", "F3", "F4"], choices=sorted(FLIGHTS))
    ap.add_argument("--no-sim-state", action="store_true", help="skip the SIM_STATE delay measurement")
    ap.add_argument("--no-gate", action="store_true", help="skip reading SITL's dataflash for the gate")
    ap.add_argument("--no-f1", action="store_true", help="skip the f1-shipped replay")
    args = ap.parse_args(argv)
    # SITL's IMU has no noise or bias (SIM_ACC*_RND 0, SIM_ACC*_BIAS 0, SIM_GYR*_RND 0): the like-for-like fit.
    sitl_imu = replace(EkfConfig(), dead_reckoning_walk_m_s_per_sqrt_s=0.0, accel_bias_std_m_s2=0.0,
                       gyro_noise_rad_s_per_sqrt_hz=0.0, gyro_bias_std_rad_s=0.0)
    variants = (("SITL's IMU", sitl_imu), ("the fake's IMU", EkfConfig()))
    print("EKF against SIM_STATE truth, sequence window. fake (SITL's IMU) / fake (the fake's default IMU errors) / "
          "SITL measured here / RESULTS.md")
    for name in args.flights:
        f = load_flight(args.data, name)
        ref = SITL_RESULTS[name]
        rows = {}
        for label, cfg in variants:
            r = replay(f, cfg)
            t, pos, vel = r.t_s, r.pos_m, r.vel_m_s
            rows[label] = (position_rms_m(f, t, pos), velocity_lag_s(f, t, vel, 0), velocity_lag_s(f, t, vel, 1),
                           *velocity_rms_m_s(f, t, vel), r.ekf, window_attitude_rms_deg(f, t, r.att_err_rad))
        sitl = (position_rms_m(f, f.ekf_t_s, f.ekf_pos_m), velocity_lag_s(f, f.ekf_t_s, f.ekf_vel_m_s, 0),
                velocity_lag_s(f, f.ekf_t_s, f.ekf_vel_m_s, 1), *velocity_rms_m_s(f, f.ekf_t_s, f.ekf_vel_m_s))
        sitl_att = window_attitude_rms_deg(f, f.t_s, f.sitl_att_err_rad)
        a, b = rows["SITL's IMU"], rows["the fake's IMU"]
        print(f"{name} ({FLIGHTS[name]}):")
        print(f"  position rms (m)  {a[0]:.3f} / {b[0]:.3f} / {sitl[0]:.3f} / {ref[0]:.3f}   "
              f"(fake vs SITL {100 * (a[0] / ref[0] - 1):+.0f} %)")
        print(f"  vN lag (s)        {a[1]:+.3f} / {b[1]:+.3f} / {sitl[1]:+.3f} / {ref[1]:+.3f}")
        print(f"  vE lag (s)        {a[2]:+.3f} / {b[2]:+.3f} / {sitl[2]:+.3f} / {ref[2]:+.3f}")
        print(f"  vN, vE rms (m/s)  {a[3]:.3f}, {a[4]:.3f} / {b[3]:.3f}, {b[4]:.3f} / {sitl[3]:.3f}, {sitl[4]:.3f}")
        print(f"  tilt error roll, pitch rms (deg, ATTITUDE - truth)  {a[6][0]:.3f}, {a[6][1]:.3f} / "
              f"{b[6][0]:.3f}, {b[6][1]:.3f} / {sitl_att[0]:.3f}, {sitl_att[1]:.3f}")
        ekf = a[5]
        smax, s99 = fake_gate_sqrt_ratio(ekf, f)
        line = (f"  gate: fake rejected {ekf.pos_rejected} of {ekf.pos_fused + ekf.pos_rejected} "
                f"(sqrt test ratio max {smax:.2f}, p99 {s99:.2f})")
        gate = None if args.no_gate else sitl_gate(args.data, name)
        if gate is not None:
            line += f"; SITL XKF4.SP >= 1 in {gate[0]} of {gate[1]} logged samples (max SP {gate[2]:.2f})"
        print(line)
    if not args.no_f1:
        print_f1_replay(args.data, [("fake EKF, SITL's IMU", sitl_imu), ("fake EKF, the fake's IMU", EkfConfig())])
    if not args.no_sim_state:
        print_sim_state_delay(args.data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
