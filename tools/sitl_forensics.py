"""Why streetnavd flew loops on ArduCopter SITL (issue 16): the numbers, from the flight logs.

    .venv/bin/python tools/sitl_forensics.py [--data DIR] [--json OUT] [--no-cache]

DIR holds ``f1-shipped/`` and ``f3-yaw6/`` (see its README.md). Findings and how to read them:
docs/sitl-forensics.md. Parsed logs are cached (pickles under the temp directory) because the
dataflash logs take ~20 s each to read.

Clocks (all converted here):

- **unix**: the tlog's 8-byte stamps (receive time of an incoming packet, send time of ours)
  and the observer's ``_t``;
- **mono**: the daemon's ``time.monotonic()``: track.csv ``t_s``, VISION_POSITION_ESTIMATE
  ``usec`` and SET_POSITION_TARGET_LOCAL_NED ``time_boot_ms``; mono -> unix from flight.json's
  ``clock`` pair (checked against the VISION_POSITION_ESTIMATE send times);
- **boot**: the autopilot's ``time_boot_ms`` (ATTITUDE, LOCAL_POSITION_NED) = the dataflash
  ``TimeUS``; boot -> unix by the least-delayed ATTITUDE (``unix - boot`` minimum, as
  streetnavd.onboard.attitude_history.BootClockMap does), per 5 s window, interpolated.

Truth: the dataflash ``SIM2`` record (SITL's own state, 400 Hz, boot time: PN/PE/PD/VN/VE/VD)
and ``SIM`` (attitude, 10 Hz); the SIM_STATE messages of the tlog and the observer carry the
same truth without a time stamp, which is what question 1 measures.

No project code is imported: the geometry is re-derived here (camera axis = body z, ZYX Euler
as streetnavd.core.geometry) so that the tool keeps working while the package changes.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import hashlib
import itertools
import json
import math
import os
import pickle
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared/data/sitl"
CACHE_DIR = Path(tempfile.gettempdir()) / "sitl_forensics_cache"
CACHE_VERSION = 4

TLOG_FIELDS = {
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "SIM_STATE": ("roll", "pitch", "yaw", "xgyro", "ygyro", "zgyro", "lat_int", "lon_int", "alt", "vn", "ve", "vd"),
    "SIMSTATE": ("roll", "pitch", "yaw", "lat", "lng"),
    "VISION_POSITION_ESTIMATE": ("usec", "x", "y", "z", "roll", "pitch", "yaw"),
    "SET_POSITION_TARGET_LOCAL_NED": ("time_boot_ms", "type_mask", "coordinate_frame", "vx", "vy", "vz", "yaw",
                                      "yaw_rate"),
    "LOCAL_POSITION_NED": ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    "GLOBAL_POSITION_INT": ("time_boot_ms", "relative_alt", "vx", "vy", "hdg"),
    "HEARTBEAT": ("custom_mode", "base_mode"),
}
DF_FIELDS = {
    "SIM2": ("TimeUS", "PN", "PE", "PD", "VN", "VE", "VD"),
    "SIM": ("TimeUS", "Roll", "Pitch", "Yaw", "Alt"),
    "XKF1": ("TimeUS", "C", "Roll", "Pitch", "Yaw", "VN", "VE", "VD", "PN", "PE", "PD"),
    "XKF3": ("TimeUS", "C", "IVN", "IVE", "IPN", "IPE", "IYAW"),
    "XKF4": ("TimeUS", "C", "SV", "SP", "SH", "FS", "TS", "SS"),
    "VISP": ("TimeUS", "RTimeUS", "CTimeMS", "PX", "PY", "PZ", "R", "P", "Y", "PErr", "AErr", "Rst", "Ign"),
    "ATT": ("TimeUS", "DesRoll", "Roll", "DesPitch", "Pitch", "DesYaw", "Yaw"),
    "PSCN": ("TimeUS", "TPN", "PN", "DVN", "TVN", "VN", "TAN", "AN"),
    "PSCE": ("TimeUS", "TPE", "PE", "DVE", "TVE", "VE", "TAE", "AE"),
    "GUIP": ("TimeUS", "Type", "vX", "vY", "vZ"),
    "MAV": ("TimeUS", "chan", "txp", "rxp", "rxdp", "tf"),
    "MODE": ("TimeUS", "Mode", "Rsn"),
    "DCM": ("TimeUS", "Roll", "Pitch", "Yaw"),
}


# ------------------------------------------------------------------------------------------------
# Loading (cached)


def _cache_key(path: Path, kind: str) -> Path:
    st = path.stat()
    h = hashlib.sha1(f"{CACHE_VERSION}|{kind}|{path.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()
    return CACHE_DIR / f"{kind}-{h[:16]}.pkl"


def _cached(path: Path, kind: str, fn, use_cache: bool):
    key = _cache_key(path, kind)
    if use_cache and key.exists():
        with key.open("rb") as fh:
            return pickle.load(fh)
    out = fn(path)
    if use_cache:
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        tmp = key.with_suffix(".tmp")
        with tmp.open("wb") as fh:
            pickle.dump(out, fh)
        os.replace(tmp, key)
    return out


def _gunzip_to_temp(path: Path) -> Path:
    fd, name = tempfile.mkstemp(suffix=path.stem)
    with os.fdopen(fd, "wb") as out, gzip.open(path, "rb") as src:
        shutil.copyfileobj(src, out, 1 << 20)
    return Path(name)


def _parse_tlog(path: Path) -> dict:
    from pymavlink import mavutil

    raw = _gunzip_to_temp(path) if path.suffix == ".gz" else path
    try:
        m = mavutil.mavlink_connection(str(raw), notimestamps=False, dialect="ardupilotmega")
        rows: dict[str, list] = {k: [] for k in TLOG_FIELDS}
        counts: dict[str, int] = {}
        seq_last: dict[tuple, int] = {}
        seq_first: dict[str, int] = {}
        seq_gaps: dict[str, int] = {}
        packets: dict[str, int] = {}
        nbytes: dict[str, int] = {}
        v1 = signed = bad = 0
        params: dict[str, float] = {}
        texts: list[tuple[float, str]] = []
        while True:
            msg = m.recv_msg()
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                bad += 1
                continue
            t = float(msg._timestamp)
            src = f"{msg.get_srcSystem()},{msg.get_srcComponent()}"
            counts[kind] = counts.get(kind, 0) + 1
            buf = msg.get_msgbuf()
            v1 += buf[0] == 0xFE
            signed += buf[0] == 0xFD and bool(buf[2] & 1)
            packets[src] = packets.get(src, 0) + 1
            nbytes[src] = nbytes.get(src, 0) + len(buf)
            s = msg.get_seq()
            if src in seq_last:
                seq_gaps[src] = seq_gaps.get(src, 0) + (s - seq_last[src] - 1) % 256
            else:
                seq_first[src] = s
            seq_last[src] = s
            if kind == "PARAM_VALUE":
                params[str(msg.param_id).rstrip("\x00")] = float(msg.param_value)
            elif kind == "STATUSTEXT":
                texts.append((t, str(msg.text)))
            if kind in rows and (kind != "HEARTBEAT" or msg.get_srcComponent() == 1):
                rows[kind].append((t, msg.get_srcComponent(), *(float(getattr(msg, f)) for f in TLOG_FIELDS[kind])))
    finally:
        if raw != path:
            raw.unlink()
    arrays = {k: np.array(v, dtype=np.float64).reshape(-1, 2 + len(TLOG_FIELDS[k])) for k, v in rows.items()}
    return {"arrays": arrays, "fields": {k: ("t_unix", "comp", *f) for k, f in TLOG_FIELDS.items()},
            "counts": counts, "packets": packets, "bytes": nbytes, "seq_first": seq_first, "seq_gaps": seq_gaps,
            "v1_frames": int(v1), "signed_frames": int(signed), "bad_data": bad, "params": params, "texts": texts}


def _parse_dataflash(path: Path) -> dict:
    from pymavlink import mavutil

    raw = _gunzip_to_temp(path) if path.suffix == ".gz" else path
    try:
        m = mavutil.mavlink_connection(str(raw))
        rows: dict[str, list] = {k: [] for k in DF_FIELDS}
        params: dict[str, float] = {}
        msgs: list[tuple[float, str]] = []
        while True:
            msg = m.recv_match(type=[*DF_FIELDS, "PARM", "MSG"])
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "PARM":
                params[msg.Name] = float(msg.Value)
            elif kind == "MSG":
                msgs.append((msg.TimeUS * 1e-6, str(msg.Message)))
            else:
                rows[kind].append(tuple(float(getattr(msg, f)) for f in DF_FIELDS[kind]))
    finally:
        if raw != path:
            raw.unlink()
    arrays = {k: np.array(v, dtype=np.float64).reshape(-1, len(DF_FIELDS[k])) for k, v in rows.items()}
    return {"arrays": arrays, "fields": DF_FIELDS, "params": params, "msgs": msgs}


def _parse_observer(path: Path) -> dict:
    rows: dict[str, list] = {"SIM_STATE": [], "LOCAL_POSITION_NED": [], "ATTITUDE": []}
    with gzip.open(path, "rt") as fh:
        for line in fh:
            d = json.loads(line)
            k = d.get("mavpackettype")
            if k == "SIM_STATE":
                rows[k].append((d["_t"], d["roll"], d["pitch"], d["yaw"], d["lat_int"], d["lon_int"], d["alt"],
                                d["vn"], d["ve"], d["vd"]))
            elif k == "LOCAL_POSITION_NED":
                rows[k].append((d["_t"], d["time_boot_ms"], d["x"], d["y"], d["z"], d["vx"], d["vy"], d["vz"]))
            elif k == "ATTITUDE":
                rows[k].append((d["_t"], d["time_boot_ms"], d["roll"], d["pitch"], d["yaw"]))
    return {k: np.array(v, dtype=np.float64) for k, v in rows.items()}


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        cols: list[list[str]] = [[] for _ in header]
        for row in reader:
            for i, v in enumerate(row):
                cols[i].append(v)
    out = {}
    for name, values in zip(header, cols, strict=True):
        try:
            out[name] = np.array([float(v) if v != "" else np.nan for v in values])
        except ValueError:
            out[name] = np.array(values, dtype=object)
    return out


class Flight:
    """One flight folder, every clock mapped to every other."""

    def __init__(self, folder: Path, use_cache: bool = True):
        self.folder = folder
        self.name = folder.name
        self.tlog = _cached(folder / "mavlink.tlog.gz", "tlog", _parse_tlog, use_cache)
        self.df = _cached(folder / "dataflash.BIN.gz", "df", _parse_dataflash, use_cache)
        self.obs = _cached(folder / "observer.jsonl.gz", "obs", _parse_observer, use_cache)
        self.flight = json.loads((folder / "flight.json").read_text())
        self.track = _read_csv(folder / "track.csv")
        self.diag = _read_csv(folder / "track.diagnostics.csv")
        self.daemon_log = [json.loads(x) for x in (folder / "daemon.log").read_text().splitlines() if x.strip()]
        o = self.flight["origin"]
        self.origin = (o["lat_deg"], o["lon_deg"], o["alt_m"])
        c = self.flight["clock"]
        self.mono_to_unix_s = c["unix_s"] - c["monotonic_s"]
        self._boot_map()
        self._truth()

    # -- access
    def t(self, kind: str) -> dict[str, np.ndarray]:
        a = self.tlog["arrays"][kind]
        return {f: a[:, i] for i, f in enumerate(self.tlog["fields"][kind])}

    def d(self, kind: str, core: int | None = 0) -> dict[str, np.ndarray]:
        a = self.df["arrays"][kind]
        names = self.df["fields"][kind]
        if core is not None and "C" in names:
            a = a[a[:, names.index("C")] == core]
        out = {f: a[:, i] for i, f in enumerate(names)}
        out["t_boot"] = out["TimeUS"] * 1e-6
        return out

    # -- clocks
    def _boot_map(self) -> None:
        att = self.t("ATTITUDE")
        off = att["t_unix"] - att["time_boot_ms"] * 1e-3
        boot = att["time_boot_ms"] * 1e-3
        edges = np.arange(boot.min(), boot.max() + 5.0, 5.0)
        centres, mins = [], []
        for a, b in itertools.pairwise(edges):
            sel = (boot >= a) & (boot < b)
            if sel.sum() > 25:
                centres.append(0.5 * (a + b))
                mins.append(off[sel].min())
        self._bm_t, self._bm_off = np.array(centres), np.array(mins)
        self.boot_offset_drift_ms = float((self._bm_off.max() - self._bm_off.min()) * 1e3)
        self.boot_recv_delay_s = off - self.boot_to_unix(boot) + boot  # ATTITUDE receive - its mapped sample time

    def boot_to_unix(self, boot_s):
        return np.asarray(boot_s) + np.interp(boot_s, self._bm_t, self._bm_off)

    def unix_to_boot(self, unix_s):
        b = np.asarray(unix_s) - np.median(self._bm_off)
        return np.asarray(unix_s) - np.interp(b, self._bm_t, self._bm_off)

    def mono_to_boot(self, mono_s):
        return self.unix_to_boot(np.asarray(mono_s) + self.mono_to_unix_s)

    # -- truth
    def _truth(self) -> None:
        s2 = self.d("SIM2", None)
        self.truth_t = s2["t_boot"]
        self.truth_ned = np.stack([s2["PN"], s2["PE"], s2["PD"]], axis=1)
        self.truth_vel = np.stack([s2["VN"], s2["VE"], s2["VD"]], axis=1)
        sim = self.d("SIM", None)
        self.truth_att_t = sim["t_boot"]
        self.truth_att = np.stack([np.radians(sim["Roll"]), np.radians(sim["Pitch"]),
                                   np.unwrap(np.radians(sim["Yaw"]))], axis=1)

    def truth_at(self, boot_s) -> tuple[np.ndarray, np.ndarray]:
        b = np.asarray(boot_s)
        p = np.stack([np.interp(b, self.truth_t, self.truth_ned[:, k]) for k in range(3)], axis=-1)
        v = np.stack([np.interp(b, self.truth_t, self.truth_vel[:, k]) for k in range(3)], axis=-1)
        return p, v

    def attitude_at(self, boot_s, rates: bool = False) -> np.ndarray:
        """ATTITUDE (the EKF's attitude, 50 Hz) interpolated over time_boot_ms: (n, 3) rpy, yaw unwrapped."""
        att = self.t("ATTITUDE")
        tb = att["time_boot_ms"] * 1e-3
        order = np.argsort(tb, kind="stable")
        tb, keep = np.unique(tb[order], return_index=True)
        idx = order[keep]
        cols = ("rollspeed", "pitchspeed", "yawspeed") if rates else ("roll", "pitch", "yaw")
        vals = [att[c][idx] for c in cols]
        if not rates:
            vals[2] = np.unwrap(vals[2])
        return np.stack([np.interp(boot_s, tb, v) for v in vals], axis=-1)

    def sim_state_ned(self, lat_int, lon_int, alt) -> np.ndarray:
        return geodetic_to_ned(lat_int * 1e-7, lon_int * 1e-7, alt, *self.origin)


def geodetic_to_ned(lat_deg, lon_deg, alt_m, lat0, lon0, alt0) -> np.ndarray:
    """Local NED of WGS84 points (pymap3d, as streetnavd.mission.geodetic_to_ned)."""
    import pymap3d

    n, e, d = pymap3d.geodetic2ned(np.asarray(lat_deg), np.asarray(lon_deg), np.asarray(alt_m), lat0, lon0, alt0)
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1)


# ------------------------------------------------------------------------------------------------
# Geometry


def look_offset_ne(rpy: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Where the optical axis (body z) meets flat ground, relative to the camera: (n, 2) metres.

    The navigator's position is (ground point at the image centre) minus this, so an attitude
    error da makes a position error ``-(look_offset(att + da) - look_offset(att))``.
    """
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    zn = cy * sp * cr + sy * sr
    ze = sy * sp * cr - cy * sr
    zd = cp * cr
    return np.stack([h * zn / zd, h * ze / zd], axis=1)


def euler_rates(rpy: np.ndarray, pqr: np.ndarray) -> np.ndarray:
    r, p = rpy[:, 0], rpy[:, 1]
    sr, cr, cp, tp = np.sin(r), np.cos(r), np.cos(p), np.tan(p)
    qr = pqr[:, 1] * sr + pqr[:, 2] * cr
    return np.stack([pqr[:, 0] + tp * qr, pqr[:, 1] * cr - pqr[:, 2] * sr, qr / cp], axis=1)


def tilt_rad(rpy: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.cos(rpy[:, 0]) * np.cos(rpy[:, 1]), -1.0, 1.0))


def share_explained(err: np.ndarray, model: np.ndarray) -> float:
    """1 - sum|err - model|^2 / sum|err - mean|^2 over both axes (model used as is)."""
    e = err - err.mean(axis=0)
    r = err - model
    r = r - r.mean(axis=0)
    return float(1.0 - np.sum(r**2) / np.sum(e**2))


def lstsq_share(err: np.ndarray, features: list[np.ndarray]) -> tuple[float, np.ndarray]:
    """Least squares of the stacked (n, 2) error on stacked (n, 2) features (a common coefficient
    per feature for both axes, plus a bias per axis): (share of the variance, coefficients)."""
    n = len(err)
    y = err.reshape(-1)
    cols = [f.reshape(-1) for f in features]
    cols += [np.tile([1.0, 0.0], n), np.tile([0.0, 1.0], n)]
    a = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ coef
    e = err - err.mean(axis=0)
    return float(1.0 - np.sum(res**2) / np.sum(e**2)), coef[:len(features)]


def rms(x) -> float:
    x = np.asarray(x)
    return float(np.sqrt(np.nanmean(x**2)))


def pct(x, q) -> float:
    return float(np.nanpercentile(np.asarray(x), q))


# ------------------------------------------------------------------------------------------------
# SIM_STATE: when was its content valid?


def sim_state_validity(f: Flight) -> dict:
    """Each tlog SIM_STATE's validity time on the boot clock, three ways, and its delay.

    - ``tau_vel``: the instant at which SITL's own logged truth (dataflash SIM2, 400 Hz) had the
      SIM_STATE's velocity (Newton on v(t) along the acceleration; only where |a| > 1 m/s^2,
      residual ~0.03 mm/s, i.e. exact);
    - ``tau_batch``: time_boot_ms of the ATTITUDE that arrived just before it (the same
      telemetry batch): tau_vel - tau_batch is 0..0.85 ms = one SITL physics step (1200 Hz);
    - the lag that best aligns SIM_STATE roll/pitch with ATTITUDE roll/pitch (the method of the
      issue): biased, because ATTITUDE (the EKF) is ~1.2 deg rms off the truth in flight.
    """
    ss = f.t("SIM_STATE")
    att = f.t("ATTITUDE")
    recv = ss["t_unix"]
    bnow = f.unix_to_boot(recv)
    tv, vv = f.truth_t, f.truth_vel[:, :2]
    acc = np.gradient(vv, tv, axis=0)
    v = np.stack([ss["vn"], ss["ve"]], axis=1)
    tau = bnow.copy()
    for _ in range(6):
        vi = np.stack([np.interp(tau, tv, vv[:, k]) for k in range(2)], axis=1)
        ai = np.stack([np.interp(tau, tv, acc[:, k]) for k in range(2)], axis=1)
        tau = tau + np.sum((v - vi) * ai, axis=1) / np.maximum(np.sum(ai**2, axis=1), 1e-9)
    a_mag = np.hypot(*np.stack([np.interp(bnow, tv, acc[:, k]) for k in range(2)], axis=1).T)
    vi = np.stack([np.interp(tau, tv, vv[:, k]) for k in range(2)], axis=1)
    good = (a_mag > 1.0) & (np.hypot(*(v - vi).T) < 1e-3)
    i = np.clip(np.searchsorted(att["t_unix"], recv, side="right") - 1, 0, None)
    tau_batch = att["time_boot_ms"][i] * 1e-3
    tau_best = np.where(good, tau, tau_batch + 0.4e-3)
    delay = recv - f.boot_to_unix(tau_best)
    # the method: SIM_STATE roll/pitch vs ATTITUDE interpolated over time_boot_ms
    rates = f.attitude_at(bnow, rates=True)
    fast = (np.hypot(rates[:, 0], rates[:, 1]) > math.radians(10.0)) & (bnow > 30.0)
    rp = np.stack([ss["roll"], ss["pitch"]], axis=1)
    grid = np.arange(-0.04, 0.2001, 0.005)
    cost = [rms(np.degrees(rp - f.attitude_at(bnow - L)[:, :2])[fast]) for L in grid]
    # ... and against the true attitude, to show why: SIM_STATE vs SIM (dataflash truth, 10 Hz)
    sim_att = np.stack([np.interp(bnow[:, None] - grid[None, :], f.truth_att_t, f.truth_att[:, k])
                        for k in range(2)], axis=-1)
    cost_truth = [rms(np.degrees(rp[fast] - sim_att[fast, j])) for j in range(len(grid))]
    # ATTITUDE (EKF) against the truth of the same instant (the batch's SIM_STATE)
    batch_ok = np.abs(tau_best - tau_batch) < 2e-3
    d_att = np.degrees(np.stack([ss["roll"] - att["roll"][i], ss["pitch"] - att["pitch"][i],
                                 np.remainder(ss["yaw"] - att["yaw"][i] + np.pi, 2 * np.pi) - np.pi], axis=1))
    air = batch_ok & (-f.sim_state_ned(ss["lat_int"], ss["lon_int"], ss["alt"])[:, 2] > 20.0)
    recv_att = att["t_unix"] - f.boot_to_unix(att["time_boot_ms"] * 1e-3)
    return {
        "n": len(recv), "n_velocity_matched": int(good.sum()),
        "tau_vel_minus_batch_ms": [pct((tau - tau_batch)[good] * 1e3, q) for q in (1, 50, 99)],
        "delay_ms": {q: pct(delay * 1e3, q) for q in (1, 5, 25, 50, 75, 95, 99)},
        "delay_ms_velocity_matched": {q: pct(delay[good] * 1e3, q) for q in (5, 50, 95)},
        "attitude_recv_delay_ms": {q: pct(recv_att * 1e3, q) for q in (5, 50, 95)},
        "attitude_lag_best_ms": float(grid[int(np.argmin(cost))] * 1e3), "attitude_lag_cost_deg": float(min(cost)),
        "attitude_lag_cost_at_0_deg": float(cost[int(np.argmin(np.abs(grid)))]),
        "truth_lag_best_ms": float(grid[int(np.argmin(cost_truth))] * 1e3),
        "truth_lag_cost_deg": float(min(cost_truth)),
        "ekf_att_err_rms_deg": [rms(d_att[air, k]) for k in range(3)],
        "ekf_att_err_mean_deg": [float(np.mean(d_att[air, k])) for k in range(3)],
        "boot_offset_drift_ms": f.boot_offset_drift_ms,
        "_tau": tau_best, "_delay": delay, "_ned": f.sim_state_ned(ss["lat_int"], ss["lon_int"], ss["alt"]),
    }


def _velocity_match(f: Flight, v_ne: np.ndarray, boot_guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boot time at which SIM2's velocity equals ``v_ne`` (Newton from ``boot_guess``), and a mask
    of the exact matches (|a| > 1 m/s^2, residual < 1 mm/s)."""
    tv, vv = f.truth_t, f.truth_vel[:, :2]
    acc = np.gradient(vv, tv, axis=0)
    tau = np.asarray(boot_guess, dtype=float).copy()
    for _ in range(6):
        vi = np.stack([np.interp(tau, tv, vv[:, k]) for k in range(2)], axis=1)
        ai = np.stack([np.interp(tau, tv, acc[:, k]) for k in range(2)], axis=1)
        tau = tau + np.sum((v_ne - vi) * ai, axis=1) / np.maximum(np.sum(ai**2, axis=1), 1e-9)
    a_mag = np.hypot(*np.stack([np.interp(boot_guess, tv, acc[:, k]) for k in range(2)], axis=1).T)
    vi = np.stack([np.interp(tau, tv, vv[:, k]) for k in range(2)], axis=1)
    return tau, (a_mag > 1.0) & (np.hypot(*(v_ne - vi).T) < 1e-3)


def observer_vs_tlog(f: Flight, val: dict) -> dict:
    """The observer's SIM_STATE (another link, SERIAL2, 10 Hz) against the tlog's (50 Hz)."""
    ss = f.t("SIM_STATE")
    ob = f.obs["SIM_STATE"]
    key = {}
    for j in range(len(ss["t_unix"])):
        k = (int(ss["lat_int"][j]), int(ss["lon_int"][j]), np.float32(ss["vn"][j]), np.float32(ss["ve"][j]),
             np.float32(ss["roll"][j]), np.float32(ss["yaw"][j]))
        key.setdefault(k, []).append(j)
    pairs = []
    for r in ob:
        js = key.get((int(r[4]), int(r[5]), np.float32(r[7]), np.float32(r[8]), np.float32(r[1]), np.float32(r[3])))
        if js is not None and len(js) == 1 and math.hypot(r[7], r[8]) > 0.5:
            pairs.append((r[0], js[0]))
    pairs_a = np.array(pairs)
    jj = pairs_a[:, 1].astype(int)
    moving = np.hypot(ob[:, 7], ob[:, 8]) > 0.5
    # every observer sample: its own validity (velocity match), its position against the tlog's
    # truth interpolated at that instant (mission frame, pymap3d)
    tau_o, ok = _velocity_match(f, ob[:, 7:9], f.unix_to_boot(ob[:, 0]))
    ok &= (tau_o > val["_tau"][0]) & (tau_o < val["_tau"][-1])  # while the daemon was there
    p_obs = f.sim_state_ned(ob[:, 4], ob[:, 5], ob[:, 6])
    p_tlog = np.stack([np.interp(tau_o, val["_tau"], val["_ned"][:, k]) for k in range(3)], axis=1)
    dp = (p_obs - p_tlog)[ok]
    d_obs = ob[ok, 0] - f.boot_to_unix(tau_o[ok])
    return {"observer_sim_state": len(ob), "observer_moving": int(moving.sum()),
            "identical_messages": len(pairs_a), "velocity_matched": int(ok.sum()),
            "observer_minus_tlog_recv_ms_identical": {q: pct((pairs_a[:, 0] - ss["t_unix"][jj]) * 1e3, q)
                                                      for q in (5, 50, 95)},
            "observer_delay_ms": {q: pct(d_obs * 1e3, q) for q in (5, 50, 95)},
            "position_diff_cm_rms_ne": [rms(dp[:, 0]) * 100, rms(dp[:, 1]) * 100],
            "observer_rate_hz": float(len(ob) / (ob[-1, 0] - ob[0, 0]))}


# ------------------------------------------------------------------------------------------------
# The estimate against truth, frame by frame


def _rolling_min(x: np.ndarray, window: int) -> np.ndarray:
    out = np.empty_like(x)
    from collections import deque

    q: deque[int] = deque()
    for i, v in enumerate(x):
        while q and x[q[-1]] >= v:
            q.pop()
        q.append(i)
        if q[0] <= i - window:
            q.popleft()
        out[i] = x[q[0]]
    return out


def reconstruct_frames(f: Flight, val: dict) -> dict:
    """Every navigated frame (track.csv row) re-made from the logs.

    - *image*: what SimStateCameraSource rendered: the newest SIM_STATE received before the
      frame stamp, moved forward to the stamp by its velocity and body rates; its content is
      valid at tau + (stamp - receive), i.e. ``latency`` = receive - tau before the stamp;
    - *used*: the attitude the navigator was given: ATTITUDE received before the stamp, time_boot_ms
      mapped by the minimum (receive - boot) over the last 250 samples, interpolated or extrapolated
      with the rates (at most 100 ms), as streetnavd.onboard.attitude_history does; yaw = track.csv yaw_rad
      (the navigator's corrected heading);
    - *truth at the stamp*: SIM_STATE (mission frame) interpolated at the stamp's boot time.
    """
    tr, dg = f.track, f.diag
    u = tr["t_s"] + f.mono_to_unix_s
    b = f.unix_to_boot(u)
    ss = f.t("SIM_STATE")
    j = np.clip(np.searchsorted(ss["t_unix"], u, side="right") - 1, 0, None)
    dt = np.clip(u - ss["t_unix"][j], 0.0, 0.2)
    ned = val["_ned"]
    vel = np.stack([ss["vn"], ss["ve"], ss["vd"]], axis=1)
    rpy_ss = np.stack([ss["roll"], ss["pitch"], ss["yaw"]], axis=1)
    er = euler_rates(rpy_ss, np.stack([ss["xgyro"], ss["ygyro"], ss["zgyro"]], axis=1))
    img_pos = ned[j] + vel[j] * dt[:, None]
    img_att = rpy_ss[j] + er[j] * dt[:, None]
    img_boot = val["_tau"][j] + dt
    tau = val["_tau"]
    truth = np.stack([np.interp(b, tau, ned[:, k]) for k in range(3)], axis=1)
    truth_v = np.stack([np.interp(b, tau, vel[:, k]) for k in range(3)], axis=1)
    # the attitude the navigator used
    att = f.t("ATTITUDE")
    boot = att["time_boot_ms"] * 1e-3
    offmin = _rolling_min(att["t_unix"] - boot, 250)
    k = np.clip(np.searchsorted(att["t_unix"], u, side="right") - 1, 0, None)
    rpy_a = np.stack([att["roll"], att["pitch"], np.unwrap(att["yaw"])], axis=1)
    er_a = euler_rates(rpy_a, np.stack([att["rollspeed"], att["pitchspeed"], att["yawspeed"]], axis=1))
    used = np.empty((len(u), 3))
    for n in range(len(u)):
        kk = k[n]
        lo = max(0, kk - 60)
        m = boot[lo:kk + 1] + offmin[kk]
        if u[n] >= m[-1]:
            used[n] = rpy_a[kk] + er_a[kk] * min(u[n] - m[-1], 0.1)
        else:
            used[n] = [np.interp(u[n], m, rpy_a[lo:kk + 1, c]) for c in range(3)]
    used_ekf_yaw = used[:, 2].copy()
    used[:, 2] = tr["yaw_rad"]
    h = -img_pos[:, 2]
    att_term = -(look_offset_ne(used, h) - look_offset_ne(img_att, h))
    rp_only = np.column_stack([used[:, :2], img_att[:, 2]])
    att_term_rp = -(look_offset_ne(rp_only, h) - look_offset_ne(img_att, h))
    est = np.stack([tr["north_m"], tr["east_m"]], axis=1)
    rep = np.stack([dg["reported_north_m"], dg["reported_east_m"]], axis=1)
    return {"u": u, "b": b, "est": est, "reported": rep, "truth": truth, "truth_v": truth_v, "img_pos": img_pos,
            "img_att": img_att, "img_boot": img_boot, "latency": b - img_boot, "used": used,
            "used_ekf_yaw": used_ekf_yaw, "h": h, "att_term": att_term, "att_term_rp": att_term_rp,
            "timing_term": img_pos[:, :2] - truth[:, :2], "fix": tr["fix"] == 1.0,
            "waypoint_index": dg["waypoint_index"], "mode": tr["mode"],
            "fix_ne": np.stack([dg["fix_north_m"], dg["fix_east_m"]], axis=1), "_tau": val["_tau"]}


def explain_error(f: Flight, fr: dict, min_h: float = 90.0) -> dict:
    """Question 2: the estimate's error and what explains it (shares of its variance, N and E
    stacked; "fixed" = the model as it is, "fit" = least squares with one free gain)."""
    fly = fr["h"] > min_h
    err = (fr["est"] - fr["truth"][:, :2])[fly]
    rep_err = (fr["reported"] - fr["truth"][:, :2])[fly]
    h = fr["h"]
    out: dict = {"frames": int(fly.sum()),
                 "rms_ne_m": [rms(err[:, 0]), rms(err[:, 1])], "rms_m": rms(np.hypot(*err.T)),
                 "max_m": float(np.max(np.hypot(*err.T))),
                 "reported_rms_m": rms(np.hypot(*rep_err.T)), "reported_max_m": float(np.max(np.hypot(*rep_err.T))),
                 "frame_latency_ms": {q: pct(fr["latency"][fly] * 1e3, q) for q in (5, 50, 95)}}
    # the attitude given to the navigator against the image's: split into the EKF's error at the
    # stamp, the latency (truth at the stamp vs truth of the image) and the heading
    ss = f.t("SIM_STATE")
    tau = fr["_tau"]
    rpy_ss = np.stack([ss["roll"], ss["pitch"], np.unwrap(ss["yaw"])], axis=1)
    truth_b = np.stack([np.interp(fr["b"], tau, rpy_ss[:, k]) for k in range(3)], axis=1)
    img, used = fr["img_att"], fr["used"]
    with_img_yaw = lambda a: np.column_stack([a[:, :2], img[:, 2]])  # noqa: E731
    terms = {
        "ekf_attitude_error": -(look_offset_ne(with_img_yaw(used), h) - look_offset_ne(with_img_yaw(truth_b), h)),
        "latency_attitude": -(look_offset_ne(with_img_yaw(truth_b), h) - look_offset_ne(img, h)),
        "heading_error": -(look_offset_ne(used, h) - look_offset_ne(with_img_yaw(used), h)),
        "all_attitude": fr["att_term"],
        "position_timing": fr["timing_term"],
    }
    d = np.degrees(used - img)
    d[:, 2] = np.remainder(d[:, 2] + 180.0, 360.0) - 180.0
    out["attitude_used_minus_image_rms_deg"] = [rms(d[fly, k]) for k in range(3)]
    de = np.degrees(used[:, :2] - truth_b[:, :2])
    out["ekf_attitude_error_rms_deg"] = [rms(de[fly, k]) for k in range(2)]
    dl = np.degrees(truth_b[:, :2] - img[:, :2])
    out["latency_attitude_rms_deg"] = [rms(dl[fly, k]) for k in range(2)]
    rows = []
    for name, m in terms.items():
        fit, coef = lstsq_share(err, [m[fly]])
        rows.append({"term": name, "rms_m": rms(np.hypot(*m[fly].T)), "share_fixed": share_explained(err, m[fly]),
                     "share_fit": fit, "gain": float(coef[0])})
    both = terms["all_attitude"] + terms["position_timing"]
    rest = err - both[fly]
    out["terms"] = rows
    out["residual_after_attitude_and_timing_rms_ne_m"] = [rms(rest[:, 0]), rms(rest[:, 1])]
    out["share_all_terms_fit"] = lstsq_share(err, [terms[k][fly] for k in
                                                    ("ekf_attitude_error", "latency_attitude", "heading_error",
                                                     "position_timing")])[0]
    # (a) the regressor: h x (ATTITUDE change over L), for L = 0..150 ms
    a0 = with_img_yaw(f.attitude_at(fr["b"]))
    scan = []
    for L_ms in range(0, 151, 10):
        a1 = with_img_yaw(f.attitude_at(fr["b"] - L_ms * 1e-3))
        m = -(look_offset_ne(a0, h) - look_offset_ne(a1, h))
        # the same from the rates: h x L x Euler rates, through the Jacobian of the look offset
        scan.append({"L_ms": L_ms, "share_fixed": share_explained(err, m[fly]) if L_ms else 0.0,
                     "share_fit": lstsq_share(err, [m[fly]])[0] if L_ms else 0.0,
                     "rms_m": rms(np.hypot(*m[fly].T))})
    out["latency_scan"] = scan
    best = max(scan, key=lambda r: r["share_fixed"])
    out["latency_scan_best"] = best
    # the rates form (h * rates * L): its gain is the latency that fits best
    att = f.t("ATTITUDE")
    tb = att["time_boot_ms"] * 1e-3
    o = np.argsort(tb)
    pqr = np.stack([np.interp(fr["b"], tb[o], att[c][o]) for c in ("rollspeed", "pitchspeed", "yawspeed")], axis=1)
    er = euler_rates(a0, pqr)
    eps = 1e-3
    a_eps = a0 - eps * np.column_stack([er[:, :2], np.zeros(len(er))])
    x_rate = -(look_offset_ne(a0, h) - look_offset_ne(a_eps, h)) / eps  # d(error)/dL at L = 0, m/s
    fit, coef = lstsq_share(err, [x_rate[fly]])
    out["rates_regression"] = {"share_fit": fit, "latency_ms": float(coef[0] * 1e3)}
    # (b) tilt: the look offset itself (an error growing with tilt), and above thresholds
    look = look_offset_ne(img, h)
    tilt = np.degrees(tilt_rad(img))
    tb_rows = []
    for lo, hi in ((0, 5), (5, 10), (10, 15), (15, 20), (20, 25), (25, 31), (31, 90)):
        sel = fly & (tilt >= lo) & (tilt < hi)
        if sel.sum() >= 5:
            e_all = (fr["est"] - fr["truth"][:, :2])[sel]
            tb_rows.append({"tilt_deg": f"{lo}-{hi}", "frames": int(sel.sum()), "rms_m": rms(np.hypot(*e_all.T)),
                            "ekf_att_err_deg": rms(np.hypot(*de[sel].T)),
                            "after_attitude_rms_m": rms(np.hypot(*(e_all - both[sel]).T))})
    out["by_tilt"] = tb_rows
    feats = [look[fly]]
    for thr in (10.0, 20.0, 30.0):
        feats.append((look * (tilt > thr)[:, None])[fly])
    out["tilt_share_fit"] = lstsq_share(err, feats)[0]
    out["tilt_share_fit_linear"] = lstsq_share(err, feats[:1])[0]
    out["tilt_max_deg"] = float(tilt[fly].max())
    out["tilt_p95_deg"] = pct(tilt[fly], 95)
    # (c) velocity: an error proportional to speed is a timing offset of the position
    fit, coef = lstsq_share(err, [fr["truth_v"][fly, :2]])
    out["velocity"] = {"share_fit": fit, "offset_ms": float(-coef[0] * 1e3)}
    # ... and the same regressors on what the attitude term leaves
    fit_r, coef_r = lstsq_share(rest, [fr["truth_v"][fly, :2]])
    out["residual_velocity"] = {"share_fit": fit_r, "offset_ms": float(-coef_r[0] * 1e3)}
    out["residual_tilt_share_fit"] = lstsq_share(rest, feats)[0]
    # (d) the landmark fixes: the error each accepted fix left, carried until the next one
    fix = fr["fix"]
    idx = np.where(fix)[0]
    carried = np.full((len(fix), 2), np.nan)
    last = None
    e_full = fr["est"] - fr["truth"][:, :2]
    for n in range(len(fix)):
        if fix[n]:
            last = e_full[n]
        if last is not None:
            carried[n] = last
    sel = fly & np.isfinite(carried[:, 0])
    err_sel = e_full[sel]
    out["fixes"] = {"accepted": int(fix.sum()), "frames_since_a_fix": int(sel.sum()),
                    "share_fixed_carried_error": share_explained(err_sel, carried[sel]),
                    "share_fit_carried_error": lstsq_share(err_sel, [carried[sel]])[0]}
    meas = fr["fix_ne"]
    ok = fix & np.isfinite(meas[:, 0]) & fly
    fix_err = meas[ok] - fr["truth"][ok, :2]
    out["fixes"].update({
        "fix_error_rms_ne_m": [rms(fix_err[:, 0]), rms(fix_err[:, 1])],
        "fix_error_share_explained_by_attitude": share_explained(fix_err, fr["att_term"][ok]),
        "fix_error_after_attitude_rms_ne_m": [rms((fix_err - fr["att_term"][ok])[:, k]) for k in (0, 1)],
        "estimate_error_at_fixes_rms_m": rms(np.hypot(*e_full[ok].T))})
    if len(idx):
        jumps = np.hypot(*np.diff(fr["est"], axis=0).T)
        out["fixes"]["estimate_jump_at_fix_m"] = {q: pct(jumps[np.clip(idx - 1, 0, None)], q) for q in (50, 95, 100)}
    return out


# ------------------------------------------------------------------------------------------------
# Question 3: the EKF


def ekf_analysis(f: Flight, fr: dict, min_h: float = 90.0) -> dict:
    params = f.df["params"]
    out: dict = {"params": {k: params.get(k) for k in ("VISO_TYPE", "VISO_DELAY_MS", "VISO_POS_M_NSE", "VISO_YAW_M_NSE",
                                                        "EK3_SRC1_POSXY", "EK3_SRC1_VELXY", "EK3_SRC1_YAW",
                                                        "EK3_POSNE_M_NSE", "EK3_POS_I_GATE")},
                 "viso_delay_in_tlog_params": "VISO_DELAY_MS" in f.tlog["params"]}
    # the EKF's time for each of our samples: VISP.CTimeMS (boot ms), the fusion time is that less
    # VISO_DELAY_MS; the image content was valid at img_boot (the frame's latency before its stamp)
    visp = f.d("VISP", None)
    stamp_us = f.track["t_s"] * 1e6
    order = np.argsort(stamp_us)
    j = np.clip(np.searchsorted(stamp_us[order], visp["RTimeUS"]), 1, len(order) - 1)
    near = np.where(np.abs(stamp_us[order][j - 1] - visp["RTimeUS"]) < np.abs(stamp_us[order][j] - visp["RTimeUS"]),
                    j - 1, j)
    hit = np.abs(stamp_us[order][near] - visp["RTimeUS"]) <= 2.0  # usec = int(t_s * 1e6); the csv rounds
    vi = np.where(hit)[0]
    fi = order[near[hit]]
    delay_ms = params.get("VISO_DELAY_MS", 0.0)
    ekf_t = visp["CTimeMS"][vi] * 1e-3 - delay_ms * 1e-3
    mism = (ekf_t - fr["img_boot"][fi]) * 1e3
    stamp_b = fr["b"][fi]
    out["visp_matched_frames"] = len(vi)
    out["ekf_time_minus_image_time_ms"] = {q: pct(mism, q) for q in (5, 50, 95)}
    out["ctime_minus_stamp_ms"] = {q: pct((visp["CTimeMS"][vi] * 1e-3 - stamp_b) * 1e3, q) for q in (5, 50, 95)}
    out["visp_ignored"] = int(np.sum(visp["Ign"] > 0))
    out["visp_perr_m"] = {q: pct(visp["PErr"], q) for q in (5, 50, 95)}
    # positions and velocities on the boot clock
    lp = f.t("LOCAL_POSITION_NED")
    tb = lp["time_boot_ms"] * 1e-3
    tau, ned = fr["_tau"], fr["_ned"]
    ss = f.t("SIM_STATE")
    vel = np.stack([ss["vn"], ss["ve"]], axis=1)
    truth_p = lambda t: np.stack([np.interp(t, tau, ned[:, k]) for k in range(2)], axis=1)  # noqa: E731
    truth_v = lambda t: np.stack([np.interp(t, tau, vel[:, k]) for k in range(2)], axis=1)  # noqa: E731
    air = np.interp(tb, tau, -ned[:, 2]) > min_h
    P = np.stack([lp["x"], lp["y"]], axis=1)
    V = np.stack([lp["vx"], lp["vy"]], axis=1)
    vpe = f.t("VISION_POSITION_ESTIMATE")
    bv = f.mono_to_boot(vpe["usec"] * 1e-6)
    o = np.argsort(bv)
    bv, E = bv[o], np.stack([vpe["x"], vpe["y"]], axis=1)[o]
    ours = lambda t: np.stack([np.interp(t, bv, E[:, k]) for k in range(2)], axis=1)  # noqa: E731
    e_ekf = P - truth_p(tb)
    out["ekf_pos_err_rms_m"] = rms(np.hypot(*e_ekf[air].T))
    out["ekf_pos_err_max_m"] = float(np.max(np.hypot(*e_ekf[air].T)))
    out["ours_at_ekf_times_err_rms_m"] = rms(np.hypot(*(ours(tb) - truth_p(tb))[air].T))
    out["ekf_minus_ours_rms_m"] = rms(np.hypot(*(P - ours(tb))[air].T))
    grid = np.round(np.arange(-1.0, 1.001, 0.02), 3)

    def best_lag(series, ref, times):
        c = [rms(np.hypot(*(series - ref(times - L))[air].T)) for L in grid]
        i = int(np.argmin(c))
        return {"lag_s": float(grid[i]), "rms_at_lag": c[i], "rms_at_0": c[int(np.argmin(np.abs(grid)))]}

    out["ekf_pos_vs_ours"] = best_lag(P, ours, tb)
    out["ekf_pos_vs_truth"] = best_lag(P, truth_p, tb)
    out["ekf_vel_vs_truth"] = best_lag(V, truth_v, tb)
    ours_air = np.interp(bv, tau, -ned[:, 2]) > min_h
    c = [rms(np.hypot(*(E - truth_p(bv - L))[ours_air].T)) for L in grid]
    out["ours_vs_truth"] = {"lag_s": float(grid[int(np.argmin(c))]), "rms_at_lag": min(c),
                            "rms_at_0": c[int(np.argmin(np.abs(grid)))]}
    # the EKF velocity: its error against the true acceleration (a lead looks like err = +k a)
    tv = f.truth_t
    acc = np.gradient(f.truth_vel[:, :2], tv, axis=0)
    a_at = np.stack([np.interp(tb, tv, acc[:, k]) for k in range(2)], axis=1)
    ev = (V - truth_v(tb))[air]
    fit, coef = lstsq_share(ev, [a_at[air]])
    out["ekf_vel_err_rms_m_s"] = rms(np.hypot(*ev.T))
    out["ekf_vel_err_vs_accel"] = {"share": fit, "k_s": float(coef[0])}
    # the other attitude sources the autopilot has: EKF lane 1, DCM (the backup AHRS), against SIM
    for key, rec, core in (("ekf_lane0", "XKF1", 0), ("ekf_lane1", "XKF1", 1), ("dcm", "DCM", None)):
        x = f.d(rec, core)
        sel = np.interp(x["t_boot"], tau, -ned[:, 2]) > min_h
        tr = np.degrees(np.stack([np.interp(x["t_boot"], f.truth_att_t, f.truth_att[:, k]) for k in range(2)], axis=1))
        out[f"{key}_att_err_rms_deg"] = [rms((x["Roll"] - tr[:, 0])[sel]), rms((x["Pitch"] - tr[:, 1])[sel])]
    # innovations (XKF3, core 0) and the position test ratio (XKF4.SP)
    x3 = f.d("XKF3", 0)
    x4 = f.d("XKF4", 0)
    air3 = np.interp(x3["t_boot"], tau, -ned[:, 2]) > min_h
    out["innovation_rms_ne_m"] = [rms(x3["IPN"][air3]), rms(x3["IPE"][air3])]
    air4 = np.interp(x4["t_boot"], tau, -ned[:, 2]) > min_h
    out["pos_test_ratio"] = {q: pct(x4["SP"][air4], q) for q in (50, 95, 100)}
    return out


# ------------------------------------------------------------------------------------------------
# Question 4: the loops


def _band_gain(x: np.ndarray, y: np.ndarray, dt: float, band: tuple[float, float]) -> tuple[float, float, float]:
    """Cross-spectral gain and phase of y against x, over the strongest part of ``band`` (Hz):
    (gain, phase deg, frequency Hz)."""
    w = np.hanning(len(x))
    X = np.fft.rfft((x - x.mean()) * w)
    Y = np.fft.rfft((y - y.mean()) * w)
    fr = np.fft.rfftfreq(len(x), dt)
    lo, hi = np.searchsorted(fr, band[0]), np.searchsorted(fr, band[1])
    pk = lo + int(np.argmax(np.abs(X[lo:hi]) ** 2))
    sl = slice(pk - 3, pk + 4)
    h = np.sum(Y[sl] * np.conj(X[sl])) / np.sum(np.abs(X[sl]) ** 2)
    return float(abs(h)), float(np.degrees(np.angle(h))), float(fr[pk])


def loops_analysis(f: Flight, fr: dict, thr1_m: float = 20.0, thr2_m: float = 1.0) -> dict:
    wps = f.flight["waypoints"]
    W = np.array([[w["north_m"], w["east_m"]] for w in wps])
    wi = fr["waypoint_index"].astype(int)
    b = fr["b"]
    t0 = b[0]
    est, tru = fr["est"], fr["truth"][:, :2]
    err = est - tru
    caps = list(np.where(np.diff(wi) != 0)[0] + 1)
    start_n, start_e = f.flight["start"]["north_m"], f.flight["start"]["east_m"]
    legs = []
    prev_i, prev_pt = 0, np.array([start_n, start_e])
    # the true track at 50 Hz (SIM_STATE) for path lengths
    tau, ned = fr["_tau"], fr["_ned"]
    sp = f.t("SET_POSITION_TARGET_LOCAL_NED")
    bs = f.unix_to_boot(sp["t_unix"])
    cmd_speed = np.hypot(sp["vx"], sp["vy"])
    for i in caps:
        w = W[wi[i - 1]]
        seg = slice(prev_i, i)
        tb0, tb1 = b[prev_i], b[i]
        m = (tau >= tb0) & (tau <= tb1)
        path = float(np.sum(np.hypot(*np.diff(ned[m, :2], axis=0).T)))
        d_est = np.hypot(*(est[seg] - w).T)
        d_tru = np.hypot(*(tru[seg] - w).T)
        # passes: local minima of the estimate's distance inside thr1 (1 s apart at least)
        passes = []
        n_idx = np.arange(prev_i, i)
        for j in range(1, len(d_est) - 1):
            if d_est[j] < thr1_m and d_est[j] <= d_est[j - 1] and d_est[j] < d_est[j + 1]:
                if passes and b[n_idx[j]] - passes[-1][0] < 1.5:
                    if d_est[j] < passes[-1][1]:
                        passes[-1] = (b[n_idx[j]], d_est[j], d_tru[j], float(np.hypot(*fr["truth_v"][n_idx[j], :2])))
                    continue
                passes.append((b[n_idx[j]], d_est[j], d_tru[j], float(np.hypot(*fr["truth_v"][n_idx[j], :2]))))
        inside = b[n_idx][d_est < thr1_m]
        t_in = float(tb1 - inside[0]) if len(inside) else 0.0
        # overshoot: how far the truth went past, after its first approach within 3 m
        close = np.where(d_tru < 3.0)[0]
        overshoot = float(d_tru[close[0]:].max()) if len(close) else float("nan")
        legs.append({
            "waypoint": wps[wi[i - 1]]["name"], "captured_s": float(tb1 - t0), "leg_s": float(tb1 - tb0),
            "straight_m": float(np.hypot(*(w - prev_pt))), "path_m": path,
            "time_inside_thr1_s": t_in, "passes_before_capture": max(0, len(passes) - 1),
            "pass_miss_est_m": [round(p[1], 2) for p in passes],
            "pass_speed_true_m_s": [round(p[3], 1) for p in passes],
            "capture_est_d_m": float(d_est[-1]), "capture_true_d_m": float(d_tru[-1]),
            "capture_est_err_m": float(np.hypot(*err[i - 1])),
            "closest_true_m": float(d_tru.min()), "overshoot_true_m": overshoot,
        })
        prev_i, prev_pt = i, w
    # hover after completion (on_complete: hover over the last waypoint)
    done = b >= b[caps[-1]]
    w_last = W[-1]
    hov = {"s": float(b[done][-1] - b[done][0]),
           "true_dist_mean_m": float(np.mean(np.hypot(*(tru[done] - w_last).T))),
           "true_dist_max_m": float(np.max(np.hypot(*(tru[done] - w_last).T))),
           "est_dist_mean_m": float(np.mean(np.hypot(*(est[done] - w_last).T))),
           "est_err_rms_m": rms(np.hypot(*err[done].T)),
           "true_speed_mean_m_s": float(np.mean(np.hypot(*fr["truth_v"][done, :2].T)))}
    # command vs truth (and the EKF) on a 10 Hz grid over the mission
    g = np.arange(b[0] + 5.0, b[-1], 0.1)
    lp = f.t("LOCAL_POSITION_NED")
    tl = lp["time_boot_ms"] * 1e-3
    tv, vv = f.truth_t, f.truth_vel
    cmd = np.stack([np.interp(g, bs, sp["vx"]), np.interp(g, bs, sp["vy"])], axis=1)
    true_v = np.stack([np.interp(g, tv, vv[:, k]) for k in range(2)], axis=1)
    ekf_v = np.stack([np.interp(g, tl, lp["vx"]), np.interp(g, tl, lp["vy"])], axis=1)
    est_p = np.stack([np.interp(g, b, est[:, k]) for k in range(2)], axis=1)
    tru_p = np.stack([np.interp(g, b, tru[:, k]) for k in range(2)], axis=1)
    lags = np.arange(0, 31) * 0.1
    c = [rms(np.hypot(*(cmd[: len(g) - n] - true_v[n:]).T)) for n in range(31)]
    ce = [rms(np.hypot(*(cmd[: len(g) - n] - ekf_v[n:]).T)) for n in range(31)]
    best, best_e = int(np.argmin(c)), int(np.argmin(ce))
    # a least-squares gain truth = k * cmd(t - lag) at that lag: amplitude ratio
    kk = float(np.sum(cmd[: len(g) - best] * true_v[best:]) / np.sum(cmd[: len(g) - best] ** 2))
    band = (0.04, 0.3)
    tf = {}
    for name, (x, y) in {"cmd_to_truth_vel": (cmd, true_v), "cmd_to_ekf_vel": (cmd, ekf_v),
                         "ekf_vel_to_truth_vel": (ekf_v, true_v), "truth_pos_to_est_pos": (tru_p, est_p)}.items():
        gains = [_band_gain(x[:, a], y[:, a], 0.1, band) for a in range(2)]
        gain = float(np.mean([q[0] for q in gains]))
        ph = float(np.mean([q[1] for q in gains]))
        fq = float(np.mean([q[2] for q in gains]))
        tf[name] = {"gain": gain, "phase_deg": ph, "freq_hz": fq, "period_s": 1.0 / fq,
                    "delay_s": -ph / 360.0 / fq}
    # the oscillation's own period: the strongest line of the true velocity in the band
    spec = np.abs(np.fft.rfft((true_v - true_v.mean(axis=0)) * np.hanning(len(g))[:, None], axis=0)) ** 2
    fq = np.fft.rfftfreq(len(g), 0.1)
    sel = (fq > band[0]) & (fq < band[1])
    p_sum = spec[sel].sum(axis=1)
    f_peak = float(fq[sel][int(np.argmax(p_sum))])
    masks = np.unique(sp["type_mask"]).astype(int).tolist()
    return {"legs": legs, "hover": hov, "type_masks": masks,
           "setpoints": len(sp["t_unix"]), "cmd_speed_max_m_s": float(cmd_speed.max()),
           "cmd_to_truth_best_lag_s": float(lags[best]), "cmd_to_truth_rms_at_lag_m_s": c[best],
           "cmd_to_truth_rms_at_0_m_s": c[0], "cmd_to_truth_gain_at_lag": kk,
           "cmd_to_ekf_best_lag_s": float(lags[best_e]), "cmd_to_ekf_rms_at_lag_m_s": ce[best_e],
           "true_speed_max_m_s": float(np.max(np.hypot(*true_v.T))),
           "transfer": tf, "truth_velocity_peak_period_s": 1.0 / f_peak,
           "path_m": float(np.sum(np.hypot(*np.diff(ned[(tau >= b[0]) & (tau <= b[-1]), :2], axis=0).T)))}


# ------------------------------------------------------------------------------------------------
# Question 4 (continued): the shipped guidance on a kinematic ArduCopter, estimate perfect or not

#: The guidance of streetnavd/core/guidance.py and core/navigator.py as flown (main ec9dd12):
#: Eq. 4 (V_av 10, V_min 4, thr1 20), braking cap sqrt(2 * 1.5 * (d - thr2/2)) + 0.3 at every
#: waypoint (brake_at_waypoints), capture d < thr2 = 1 m on the estimate, slew 1.5 m/s^2, hold over
#: the last waypoint at 0.6 1/s (cap 3 m/s) when complete. The vehicle: velocity loop 2 1/s
#: through a 2.5 m/s^2 acceleration and 5 m/s^3 jerk limit after 0.1 s: 0 -> 5 m/s, 10 % at
#: 0.55 s, 10-90 % in 1.76 s (sysid/RESULTS.md: 0.53-0.57 s, 1.7-1.9 s on SITL).


def guidance_sim(waypoints: np.ndarray, err_fn=None, thr2_m: float = 1.0, lag_s: float = 0.1, hold_s: float = 25.0,
                 t_max_s: float = 600.0) -> dict:
    dt, fdt = 0.0025, 0.05
    nsub = round(fdt / dt)
    p, v, a, sp = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    buf = [np.zeros(2)] * max(1, round(lag_s / dt))
    k, prev, t, path, caps, done_t, hold = 0, np.zeros(2), 0.0, 0.0, [], None, []
    while t < t_max_s:
        est = p + (err_fn(t) if err_fn is not None else 0.0)
        if k < len(waypoints) and math.hypot(*(waypoints[k] - est)) < thr2_m:
            caps.append((t, float(math.hypot(*(waypoints[k] - p)))))
            prev, k = waypoints[k], k + 1
            if k == len(waypoints):
                done_t = t
        if k < len(waypoints):
            dn = waypoints[k] - est
            d = math.hypot(*dn)
            dd = min(d, math.hypot(*(est - prev)))
            speed = 10.0 if dd > 20.0 else max(dd / 20.0 * 10.0, 4.0)
            speed = min(speed, math.sqrt(2 * 1.5 * max(0.0, d - thr2_m / 2)) + 0.3)
        else:
            dn = waypoints[-1] - est
            d = math.hypot(*dn)
            speed = min(0.6 * d, 3.0)
            hold.append(math.hypot(*(waypoints[-1] - p)))
            if t - done_t > hold_s:
                break
        cmd = speed * dn / d if d > 1e-6 else np.zeros(2)
        dv = cmd - sp
        n = math.hypot(*dv)
        if n > 1.5 * fdt:
            dv *= 1.5 * fdt / n
        sp = sp + dv
        for _ in range(nsub):
            buf.append(sp.copy())
            c = buf.pop(0)
            ad = 2.0 * (c - v)
            na = math.hypot(*ad)
            if na > 2.5:
                ad *= 2.5 / na
            da = ad - a
            nj = math.hypot(*da)
            if nj > 5.0 * dt:
                da *= 5.0 * dt / nj
            a = a + da
            v = v + a * dt
            step = v * dt
            path += math.hypot(*step)
            p = p + step
        t += fdt
    return {"mission_s": done_t, "path_m": path, "captures": len(caps),
            "capture_true_d_m": [round(c[1], 2) for c in caps],
            "hover_mean_m": float(np.mean(hold)) if hold else None,
            "hover_max_m": float(np.max(hold)) if hold else None}


def guidance_experiments(f: Flight, fr: dict) -> list[dict]:
    W = np.array([[w["north_m"], w["east_m"]] for w in f.flight["waypoints"]])
    start = [x for x in f.daemon_log if x.get("event") == "mission_start"]
    from datetime import datetime

    t_ms = datetime.fromisoformat(start[0]["timestamp"].replace("Z", "+00:00")).timestamp()
    tt = fr["b"] - float(f.unix_to_boot(t_ms))
    e = fr["est"] - fr["truth"][:, :2]

    def replay(t):
        return np.array([np.interp(t, tt, e[:, 0]), np.interp(t, tt, e[:, 1])])

    def circle(period_s, amp=3.0):
        w = 2 * math.pi / period_s
        return lambda t: amp * np.array([math.sin(w * t), math.cos(1.1 * w * t)])

    cases = [("estimate = truth", None, 1.0, 0.1), ("estimate = truth, vehicle +0.4 s late", None, 1.0, 0.5),
             ("f1's error replayed (open loop, by mission time)", replay, 1.0, 0.1),
             ("f1's error replayed, thr2 = 3 m", replay, 3.0, 0.1),
             ("3 m error circling at 8 s", circle(8.0), 1.0, 0.1),
             ("3 m error circling at 12 s", circle(12.0), 1.0, 0.1),
             ("3 m error circling at 20 s", circle(20.0), 1.0, 0.1)]
    rows = []
    for name, fn, thr2, lag in cases:
        r = guidance_sim(W, fn, thr2, lag)
        r["case"] = name
        rows.append(r)
    return rows


# ------------------------------------------------------------------------------------------------
# Question 5: link_bad_data


BANNER = "\n\nInit ArduCopter V4.7.0-dev (90700977)\n\nFree RAM: 131072\n"


def parser_bad_data_count(noise: bytes, packets: list[bytes]) -> int:
    """BAD_DATA the daemon's parser makes of ``noise`` ahead of real packets, read as pymavlink's
    TCP connection reads: ``bytes_needed()`` at a time (8 bytes while it hunts for a frame)."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    mav = dialect.MAVLink(None)
    mav.robust_parsing = True
    stream = bytearray(noise + b"".join(packets))
    pos = bad = 0
    while pos < len(stream):
        n = mav.bytes_needed()
        chunk = bytes(stream[pos:pos + n])
        pos += len(chunk)
        m = mav.parse_char(chunk)
        while m is not None:
            bad += m.get_type() == "BAD_DATA"
            m = mav.parse_char(b"")
    return bad


def bad_data_analysis(f: Flight) -> dict:
    tl = f.tlog
    stop = [x for x in f.daemon_log if x.get("event") == "daemon_stopped"]
    from datetime import datetime

    mav = f.d("MAV", None)
    ch0 = mav["chan"] == 0
    t_stop = datetime.fromisoformat(stop[0]["timestamp"].replace("Z", "+00:00")).timestamp()
    b_stop = float(f.unix_to_boot(t_stop))
    before = ch0 & (mav["t_boot"] <= b_stop)
    last = np.where(before)[0][-1]
    # three real packets of the flight (their bytes as logged) behind the candidate noise
    from pymavlink import mavutil

    raw = _gunzip_to_temp(f.folder / "mavlink.tlog.gz")
    try:
        m = mavutil.mavlink_connection(str(raw), notimestamps=False, dialect="ardupilotmega")
        pk = []
        while len(pk) < 3:
            msg = m.recv_msg()
            if msg is None:
                break
            pk.append(bytes(msg.get_msgbuf()))
    finally:
        raw.unlink()
    per_len = {n: parser_bad_data_count(b"x" * n, pk) for n in (1, 8, 9, 58, 100, 177, 184, 185)}
    return {
        "link_bad_data": stop[0].get("link_bad_data"), "link_bad_values": stop[0].get("link_bad_values"),
        "link_signature_rejections": stop[0].get("link_signature_rejections"),
        "tlog_bad_data_records": tl["bad_data"], "mavlink1_frames": tl["v1_frames"],
        "signed_frames": tl["signed_frames"],
        "seq_first": tl["seq_first"], "seq_gaps": tl["seq_gaps"], "packets_in_tlog": tl["packets"],
        "autopilot_txp_chan0_at_daemon_stop": int(mav["txp"][last]), "autopilot_rxp_chan0": int(mav["rxp"][last]),
        "autopilot_rxdp_chan0": int(mav["rxdp"][last]), "autopilot_txp_chan0_final": int(mav["txp"][ch0][-1]),
        "unknown_message_types_in_tlog": sorted(k for k in tl["counts"] if k.startswith("UNKNOWN")),
        "bad_data_per_noise_bytes": per_len, "banner_bytes": len(BANNER),
        "banner_bad_data": parser_bad_data_count(BANNER.encode(), pk),
    }


# ------------------------------------------------------------------------------------------------
# Question 6: f3, the heading fed back


def yaw_feedback(f: Flight) -> dict:
    vpe, att, ss = f.t("VISION_POSITION_ESTIMATE"), f.t("ATTITUDE"), f.t("SIM_STATE")
    hb = f.t("HEARTBEAT")
    armed_t = hb["t_unix"][(hb["base_mode"].astype(int) & 128) > 0]
    t_arm = float(armed_t[0]) if len(armed_t) else float("nan")
    alt = lambda u: np.interp(u, ss["t_unix"], ss["alt"] - f.origin[2])  # noqa: E731
    t0 = float(att["t_unix"][0])
    u_end = float(min(vpe["t_unix"][-1], att["t_unix"][-1], ss["t_unix"][-1]))
    deg = lambda x: np.degrees(np.unwrap(x))  # noqa: E731
    series = {"vpe": (vpe["t_unix"], deg(vpe["yaw"])), "attitude": (att["t_unix"], deg(att["yaw"])),
              "truth": (ss["t_unix"], deg(ss["yaw"]))}

    def at(name, u):
        t, y = series[name]
        return float(np.interp(u, t, y))

    def wrap(x):
        return float((x + 180.0) % 360.0 - 180.0)

    rows = []
    for u in np.arange(t0, u_end, 2.0):
        rows.append({"t_s": round(float(u - t0), 1), "alt_m": round(float(alt(u)), 1),
                     "vpe_yaw_deg": round(wrap(at("vpe", u)), 1), "attitude_yaw_deg": round(wrap(at("attitude", u)), 1),
                     "true_yaw_deg": round(wrap(at("truth", u)), 1),
                     "vpe_minus_attitude_deg": round(wrap(at("vpe", u) - at("attitude", u)), 1)})

    def rate(name, lo, hi):
        t, y = series[name]
        sel = (t >= lo) & (t < hi)
        if sel.sum() < 5:
            return float("nan")
        return float(np.polyfit(t[sel] - lo, y[sel], 1)[0])

    ms = [x for x in f.daemon_log if x.get("event") == "mission_start"]
    from datetime import datetime

    t_ms = datetime.fromisoformat(ms[0]["timestamp"].replace("Z", "+00:00")).timestamp() if ms else u_end
    phases = {"ground (link up -> arm)": (t0 + 1.0, t_arm), "climb (arm + 2 s -> mission start)": (t_arm + 2.0, t_ms)}
    ph = {}
    for name, (lo, hi) in phases.items():
        ph[name] = {"s": float(hi - lo), **{f"{k}_rate_deg_s": rate(k, lo, hi) for k in series}}
        t, y = series["vpe"]
        ta, ya = series["attitude"]
        sel = (t >= lo) & (t < hi)
        d = np.array([wrap(a) for a in y[sel] - np.interp(t[sel], ta, ya)])
        ph[name]["vpe_minus_attitude_deg_median"] = float(np.median(d))
        ph[name]["vpe_minus_attitude_deg_p5_p95"] = [pct(d, 5), pct(d, 95)]
    return {"rows": rows, "phases": ph, "t_arm_s": t_arm - t0, "t_mission_start_s": t_ms - t0,
            "params": {k: f.df["params"].get(k) for k in ("EK3_SRC1_YAW", "VISO_YAW_M_NSE", "EK3_YAW_I_GATE")},
            "heading_calibrated": [x for x in f.daemon_log if x.get("event") == "heading_calibrated"]}


# ------------------------------------------------------------------------------------------------
# Report


def sysid_ekf_reference(data: Path) -> list[dict]:
    """The EKF's attitude error and velocity lag in the sysid flights (no streetnavd): the same
    SITL with a good position source, for comparison with f1. ATTITUDE is paired with the
    SIM_STATE right after it (the same telemetry batch, < 5 ms apart)."""
    rows = []
    for name in ("gps_steps", "extnav_truth", "extnav_truth_delayed", "odometry_velocity"):
        path = data / "sysid" / name / "obs.jsonl.gz"
        if not path.exists():
            continue
        A, S, L = [], [], []
        with gzip.open(path, "rt") as fh:
            for line in fh:
                d = json.loads(line)
                k = d.get("mavpackettype")
                if k == "ATTITUDE":
                    A.append((d["_t"], d["time_boot_ms"], d["roll"], d["pitch"], d["yaw"]))
                elif k == "SIM_STATE":
                    S.append((d["_t"], d["roll"], d["pitch"], d["yaw"], d["vn"], d["ve"], d["alt"]))
                elif k == "LOCAL_POSITION_NED":
                    L.append((d["_t"], d["time_boot_ms"], d["vx"], d["vy"]))
        A, S, L = np.array(A), np.array(S), np.array(L)
        i = np.clip(np.searchsorted(A[:, 0], S[:, 0], side="right") - 1, 0, None)
        ok = (S[:, 0] - A[i, 0] < 0.005) & (S[:, 6] - 120.0 > 20.0)
        d = np.degrees(S[:, 1:4] - A[i, 2:5])
        d[:, 2] = np.remainder(d[:, 2] + 180.0, 360.0) - 180.0
        tb = A[i, 1] * 1e-3
        lb = L[:, 1] * 1e-3
        air = np.interp(lb, tb[ok], S[ok, 6]) - 120.0 > 20.0
        best = min((rms(np.hypot(*(L[air, 2:4] - np.stack([np.interp(lb[air] - lag, tb[ok], S[ok, 4 + k])
                                                            for k in range(2)], axis=1)).T)), lag)
                   for lag in np.round(np.arange(-0.6, 0.601, 0.02), 3))
        rows.append({"flight": name, "att_err_rms_deg": [rms(d[ok, k]) for k in range(3)],
                     "ekf_vel_best_lag_s": float(best[1]), "ekf_vel_err_rms_at_lag": best[0]})
    return rows


def project_truth_delay_estimate(f: Flight) -> dict | None:
    """What streetnavd.onboard.camera.truth_delay (added after these flights; SIM_STATE vs ATTITUDE at
    candidate delays) reports on this flight's messages, if the module is there."""
    try:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from streetnavd.onboard.camera.truth_delay import TruthDelayEstimator
    except Exception:
        return None
    att, ss = f.t("ATTITUDE"), f.t("SIM_STATE")
    events = sorted([(t, 0, i) for i, t in enumerate(att["t_unix"])] + [(t, 1, i) for i, t in enumerate(ss["t_unix"])])
    est = TruthDelayEstimator()
    for _t, kind, i in events:
        if kind == 0:
            est.observe_attitude(float(att["t_unix"][i]), att["time_boot_ms"][i] * 1e-3, float(att["roll"][i]),
                                 float(att["pitch"][i]))
        else:
            est.observe_truth(float(ss["t_unix"][i]), float(ss["roll"][i]), float(ss["pitch"][i]))
    return {"delay_ms": float(getattr(est, "delay_s", float("nan"))) * 1e3,
            "trusted": bool(getattr(est, "trusted", False))}


def _fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, (list, tuple)):
        return " / ".join(_fmt(v, nd) for v in x)
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def analyse(data: Path, use_cache: bool = True) -> dict:
    f1 = Flight(data / "f1-shipped", use_cache)
    val = sim_state_validity(f1)
    fr = reconstruct_frames(f1, val)
    fr["_ned"] = val["_ned"]
    out = {"q1": {**{k: v for k, v in val.items() if not k.startswith("_")}, "observer": observer_vs_tlog(f1, val),
                  "project_truth_delay": project_truth_delay_estimate(f1)},
           "q2": explain_error(f1, fr), "q3": ekf_analysis(f1, fr), "q3_sysid": sysid_ekf_reference(data),
           "q4": loops_analysis(f1, fr), "q4_sim": guidance_experiments(f1, fr), "q5": {"f1": bad_data_analysis(f1)}}
    f3p = data / "f3-yaw6"
    if f3p.exists():
        f3 = Flight(f3p, use_cache)
        out["q5"]["f3"] = bad_data_analysis(f3)
        out["q6"] = yaw_feedback(f3)
        v3 = sim_state_validity(f3)
        out["q1"]["f3_delay_ms"] = v3["delay_ms"]
    return out


def report(o: dict) -> str:
    L = []
    q1 = o["q1"]
    L.append("## 1. SIM_STATE's delay (f1)")
    L.append(f"- delay receive - validity (ms): p5 {_fmt(q1['delay_ms'][5], 1)}, p25 {_fmt(q1['delay_ms'][25], 1)}, "
             f"median {_fmt(q1['delay_ms'][50], 1)}, p75 {_fmt(q1['delay_ms'][75], 1)}, p95 "
             f"{_fmt(q1['delay_ms'][95], 1)}, "
             f"p99 {_fmt(q1['delay_ms'][99], 1)}  (velocity-matched subset n={q1['n_velocity_matched']}: "
             f"median {_fmt(q1['delay_ms_velocity_matched'][50], 1)})")
    L.append(f"- validity - batch ATTITUDE time_boot_ms (ms): {_fmt(q1['tau_vel_minus_batch_ms'])}  (p1/p50/p99)")
    L.append(f"- ATTITUDE receive delay (ms): {_fmt(list(q1['attitude_recv_delay_ms'].values()), 1)} (p5/p50/p95)")
    L.append(f"- issue's method (SIM_STATE vs ATTITUDE roll/pitch): best lag {_fmt(q1['attitude_lag_best_ms'], 0)} ms, "
             f"residual {_fmt(q1['attitude_lag_cost_deg'])} deg (at 0 ms: {_fmt(q1['attitude_lag_cost_at_0_deg'])}); "
             f"against the dataflash truth: best {_fmt(q1['truth_lag_best_ms'], 0)} ms, residual "
             f"{_fmt(q1['truth_lag_cost_deg'])} deg")
    L.append(f"- ATTITUDE (EKF) - truth in flight, rms roll/pitch/yaw deg: {_fmt(q1['ekf_att_err_rms_deg'])}")
    L.append(f"- boot->unix offset drift over the flight: {_fmt(q1['boot_offset_drift_ms'], 1)} ms")
    ob = q1["observer"]
    L.append(f"- observer: {ob['observer_sim_state']} SIM_STATE at {_fmt(ob['observer_rate_hz'], 1)} Hz, "
             f"{ob['identical_messages']} byte-identical to the tlog's; position vs tlog truth at the same instant "
             f"rms N/E {_fmt(ob['position_diff_cm_rms_ne'], 2)} cm; observer delay (ms) "
             f"{_fmt(list(ob['observer_delay_ms'].values()), 1)}; identical messages reached the observer "
             f"{_fmt(-ob['observer_minus_tlog_recv_ms_identical'][50], 1)} ms before the daemon (median)")
    if q1.get("project_truth_delay"):
        r = q1["project_truth_delay"]
        L.append(f"- streetnavd.onboard.camera.truth_delay on these messages: {_fmt(r['delay_ms'], 1)} ms, trusted "
                 f"{r['trusted']}")
    if "f3_delay_ms" in q1:
        L.append(f"- f3: delay median {_fmt(q1['f3_delay_ms'][50], 1)} ms, p95 {_fmt(q1['f3_delay_ms'][95], 1)}")
    q2 = o["q2"]
    L.append("\n## 2. The estimate's error (f1, frames above 90 m)")
    L.append(f"- frames {q2['frames']}: rms N/E {_fmt(q2['rms_ne_m'])} m, horizontal rms {_fmt(q2['rms_m'])} m, "
             f"max {_fmt(q2['max_m'])} m (reported: {_fmt(q2['reported_rms_m'])} / {_fmt(q2['reported_max_m'])})")
    L.append(f"- frame latency (stamp - image content) ms p5/p50/p95: {_fmt(list(q2['frame_latency_ms'].values()), 1)}")
    L.append(f"- attitude given - image attitude rms r/p/y deg: {_fmt(q2['attitude_used_minus_image_rms_deg'])}; "
             f"of which EKF error {_fmt(q2['ekf_attitude_error_rms_deg'])}, latency "
             f"{_fmt(q2['latency_attitude_rms_deg'])}")
    L.append("\n| term | rms m | share (as is) | share (fit) | gain |\n|---|---|---|---|---|")
    for r in q2["terms"]:
        L.append(f"| {r['term']} | {_fmt(r['rms_m'])} | {_fmt(r['share_fixed'])} | {_fmt(r['share_fit'])} | "
                 f"{_fmt(r['gain'])} |")
    L.append(f"\nall four fitted together: {_fmt(q2['share_all_terms_fit'])}; left after attitude+timing rms N/E "
             f"{_fmt(q2['residual_after_attitude_and_timing_rms_ne_m'])} m")
    L.append("\n| L ms | share (as is) | share (fit) | rms m |\n|---|---|---|---|")
    for r in q2["latency_scan"]:
        if r["L_ms"] % 20 == 0 or r["L_ms"] == q2["latency_scan_best"]["L_ms"]:
            L.append(f"| {r['L_ms']} | {_fmt(r['share_fixed'])} | {_fmt(r['share_fit'])} | {_fmt(r['rms_m'])} |")
    L.append(f"\nrates form: best latency {_fmt(q2['rates_regression']['latency_ms'], 0)} ms, share "
             f"{_fmt(q2['rates_regression']['share_fit'])}")
    L.append(f"tilt: share (look offset + steps at 10/20/30 deg) {_fmt(q2['tilt_share_fit'])} (linear only "
             f"{_fmt(q2['tilt_share_fit_linear'])}); of the residual {_fmt(q2['residual_tilt_share_fit'])}; "
             f"tilt p95 {_fmt(q2['tilt_p95_deg'], 1)}, max {_fmt(q2['tilt_max_deg'], 1)} deg")
    L.append("\n| tilt deg | frames | error rms m | EKF att err deg | after attitude term m |\n|---|---|---|---|---|")
    for r in q2["by_tilt"]:
        L.append(f"| {r['tilt_deg']} | {r['frames']} | {_fmt(r['rms_m'])} | {_fmt(r['ekf_att_err_deg'])} | "
                 f"{_fmt(r['after_attitude_rms_m'])} |")
    L.append(f"\nvelocity: share {_fmt(q2['velocity']['share_fit'])}, as a timing offset "
             f"{_fmt(q2['velocity']['offset_ms'], 0)} ms; "
             f"of the residual: share {_fmt(q2['residual_velocity']['share_fit'])}, "
             f"{_fmt(q2['residual_velocity']['offset_ms'], 0)} ms")
    fx = q2["fixes"]
    L.append(f"fixes: {fx['accepted']} accepted; fix error rms N/E {_fmt(fx['fix_error_rms_ne_m'])} m, explained by "
             "the "
             f"attitude term {_fmt(fx['fix_error_share_explained_by_attitude'], 3)}, left "
             f"{_fmt(fx['fix_error_after_attitude_rms_ne_m'])} m; "
             f"carried-from-last-fix share {_fmt(fx['share_fixed_carried_error'])} (fit "
             f"{_fmt(fx['share_fit_carried_error'])})")
    q3 = o["q3"]
    L.append("\n## 3. The EKF (f1)")
    L.append(f"- params: {q3['params']}; VISO_DELAY_MS in the tlog's PARAM_VALUE: {q3['viso_delay_in_tlog_params']}")
    L.append(f"- EKF fusion time (VISP.CTimeMS - VISO_DELAY_MS) - image time, ms p5/p50/p95: "
             f"{_fmt(list(q3['ekf_time_minus_image_time_ms'].values()), 1)}")
    L.append(f"- EKF position error rms {_fmt(q3['ekf_pos_err_rms_m'])} m (max {_fmt(q3['ekf_pos_err_max_m'])}); ours "
             "at "
             f"the same instants {_fmt(q3['ours_at_ekf_times_err_rms_m'])}; EKF - ours "
             f"{_fmt(q3['ekf_minus_ours_rms_m'])}")
    for k in ("ekf_pos_vs_ours", "ekf_pos_vs_truth", "ekf_vel_vs_truth", "ours_vs_truth"):
        r = q3[k]
        L.append(f"- {k}: best lag {_fmt(r['lag_s'])} s (rms {_fmt(r['rms_at_lag'])} vs {_fmt(r['rms_at_0'])} at 0)")
    L.append(f"- EKF velocity error rms {_fmt(q3['ekf_vel_err_rms_m_s'])} m/s; on the true acceleration: k "
             f"{_fmt(q3['ekf_vel_err_vs_accel']['k_s'])} s, share {_fmt(q3['ekf_vel_err_vs_accel']['share'])}")
    L.append(f"- innovations rms N/E {_fmt(q3['innovation_rms_ne_m'])} m; VISP.PErr p50 {_fmt(q3['visp_perr_m'][50])} "
             "m; "
             f"SP test ratio p50/p95/max {_fmt(list(q3['pos_test_ratio'].values()))}")
    L.append(f"- roll/pitch error rms deg: EKF lane 0 {_fmt(q3['ekf_lane0_att_err_rms_deg'])}, lane 1 "
             f"{_fmt(q3['ekf_lane1_att_err_rms_deg'])}, DCM {_fmt(q3['dcm_att_err_rms_deg'])}")
    for r in o["q3_sysid"]:
        L.append(f"- sysid {r['flight']}: ATTITUDE - truth rms r/p/y {_fmt(r['att_err_rms_deg'])} deg, EKF velocity "
                 f"best lag {_fmt(r['ekf_vel_best_lag_s'])} s")
    q4 = o["q4"]
    L.append("\n## 4. The loops (f1)")
    L.append("\n| wp | captured s | leg s | straight m | path m | inside thr1 s | passes | est miss per pass m | "
             "true speed per pass m/s | capture: est d / true d / est err m | closest true m "
             "|\n|---|---|---|---|---|---|---|---|---|---|---|")
    for r in q4["legs"]:
        L.append(f"| {r['waypoint']} | {_fmt(r['captured_s'], 1)} | {_fmt(r['leg_s'], 1)} | "
                 f"{_fmt(r['straight_m'], 0)} | "
                 f"{_fmt(r['path_m'], 0)} | {_fmt(r['time_inside_thr1_s'], 1)} | {r['passes_before_capture']} | "
                 f"{' '.join(f'{x:g}' for x in r['pass_miss_est_m'])} | "
                 f"{' '.join(f'{x:g}' for x in r['pass_speed_true_m_s'])} | "
                 f"{_fmt(r['capture_est_d_m'])} / {_fmt(r['capture_true_d_m'])} / {_fmt(r['capture_est_err_m'])} | "
                 f"{_fmt(r['closest_true_m'])} |")
    h = q4["hover"]
    L.append(f"\nhover {_fmt(h['s'], 0)} s: true distance mean {_fmt(h['true_dist_mean_m'])} max "
             f"{_fmt(h['true_dist_max_m'])} m, "
             f"estimate's {_fmt(h['est_dist_mean_m'])} m, error rms {_fmt(h['est_err_rms_m'])} m, speed "
             f"{_fmt(h['true_speed_mean_m_s'])} m/s")
    L.append(f"setpoints {q4['setpoints']}, type_mask {q4['type_masks']}; command -> truth velocity: best lag "
             f"{_fmt(q4['cmd_to_truth_best_lag_s'], 1)} s (rms {_fmt(q4['cmd_to_truth_rms_at_lag_m_s'])} vs "
             f"{_fmt(q4['cmd_to_truth_rms_at_0_m_s'])} m/s at 0), gain {_fmt(q4['cmd_to_truth_gain_at_lag'])}; "
             f"command -> EKF: {_fmt(q4['cmd_to_ekf_best_lag_s'], 1)} s (rms {_fmt(q4['cmd_to_ekf_rms_at_lag_m_s'])})")
    L.append(f"oscillation: true velocity's strongest period {_fmt(q4['truth_velocity_peak_period_s'], 1)} s")
    L.append("\n| at the oscillation | gain | phase deg | delay s | period s |\n|---|---|---|---|---|")
    for k, r in q4["transfer"].items():
        L.append(f"| {k} | {_fmt(r['gain'])} | {_fmt(r['phase_deg'], 1)} | {_fmt(r['delay_s'])} | "
                 f"{_fmt(r['period_s'], 1)} |")
    L.append("\n| guidance on a kinematic ArduCopter | mission s | path m | captures | hover mean / max m "
             "|\n|---|---|---|---|---|")
    for r in o["q4_sim"]:
        L.append(f"| {r['case']} | {_fmt(r['mission_s'], 0)} | {_fmt(r['path_m'], 0)} | {r['captures']} | "
                 f"{_fmt(r['hover_mean_m'], 1)} / {_fmt(r['hover_max_m'], 1)} |")
    L.append("\n## 5. link_bad_data")
    for name, r in o["q5"].items():
        L.append(f"- {name}: {r['link_bad_data']} counted; tlog: MAVLink1 {r['mavlink1_frames']}, signed "
                 f"{r['signed_frames']}, unknown ids {r['unknown_message_types_in_tlog']}, first seq {r['seq_first']}, "
                 f"seq gaps {r['seq_gaps']}, packets {r['packets_in_tlog']}; autopilot MAV chan 0: txp final "
                 f"{r['autopilot_txp_chan0_final']}, rxp {r['autopilot_rxp_chan0']} (at the daemon's stop), rxdp "
                 f"{r['autopilot_rxdp_chan0']}")
    r = o["q5"]["f1"]
    L.append(f"- the daemon's parser on noise bytes before a frame: {r['bad_data_per_noise_bytes']} (bytes: BAD_DATA); "
             f"the {r['banner_bytes']}-byte boot banner alone: {r['banner_bad_data']}")
    if "q6" in o:
        q6 = o["q6"]
        L.append("\n## 6. f3 (EK3_SRC1_YAW 6): the heading")
        L.append(f"- params {q6['params']}; armed at {_fmt(q6['t_arm_s'], 1)} s, mission start "
                 f"{_fmt(q6['t_mission_start_s'], 1)} s")
        for k, r in q6["phases"].items():
            L.append(f"- {k} ({_fmt(r['s'], 1)} s): rates deg/s sent {_fmt(r['vpe_rate_deg_s'], 1)}, ATTITUDE "
                     f"{_fmt(r['attitude_rate_deg_s'], 1)}, truth {_fmt(r['truth_rate_deg_s'], 1)}; sent - ATTITUDE "
                     "median "
                     f"{_fmt(r['vpe_minus_attitude_deg_median'], 1)} (p5/p95 "
                     f"{_fmt(r['vpe_minus_attitude_deg_p5_p95'], 1)})")
        L.append("\n| t s | alt m | sent yaw | ATTITUDE yaw | true yaw | sent - ATTITUDE |\n|---|---|---|---|---|---|")
        for r in q6["rows"][::2]:
            L.append(f"| {r['t_s']} | {r['alt_m']} | {r['vpe_yaw_deg']} | {r['attitude_yaw_deg']} | "
                     f"{r['true_yaw_deg']} | "
                     f"{r['vpe_minus_attitude_deg']} |")
    return "\n".join(L)


def _json_default(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return str(x)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help=f"flights folder (default {DEFAULT_DATA})")
    ap.add_argument("--json", type=Path, help="also write every number as JSON here")
    ap.add_argument("--no-cache", action="store_true", help="parse the logs again")
    args = ap.parse_args(argv)
    if not (args.data / "f1-shipped").is_dir():
        print(f"{args.data}: no f1-shipped/ folder", file=sys.stderr)
        return 2
    o = analyse(args.data, use_cache=not args.no_cache)
    print(report(o))
    if args.json:
        args.json.write_text(json.dumps(o, indent=1, default=_json_default))
    return 0


if __name__ == "__main__":
    sys.exit(main())
