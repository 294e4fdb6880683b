#!/usr/bin/env python3
"""Could the daemon level its frames with a better attitude than the EKF's? Measured on real ArduCopter SITL.

    .venv/bin/python tools/attitude_sources_sitl.py [--data ../shared/data/sitl]

Every camera position the daemon computes is levelled with ATTITUDE, the autopilot EKF's attitude, so
the EKF's tilt error times the height is in all of them (docs/arducopter.md 4f). This prints, for the
SITL flights in ``--data`` (dataflash and tlog, SIM/SIM_STATE as truth), the roll/pitch error of what
a companion could use instead:

- ``ATT`` (what ATTITUDE reports: EKF3) and ``AHR2`` (the DCM backup AHRS, streamed as AHRS2), in
  flight (CTUN altitude > 5 m);
- the attitude carried forward from a true start by integrating ATTITUDE's body rates (the
  bias-corrected gyro, 50 Hz as streamed), against the same integration of SIM_STATE's true rates
  at the same 50 Hz (what sampling alone costs), over 10 and 20 s windows.
"""

from __future__ import annotations

import argparse
import gzip
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from streetnavd.core.geometry import rotation_ned_from_body, rotations_from_vectors


def _unpacked(path: Path, tmp: Path) -> str:
    out = tmp / path.name.removesuffix(".gz")
    with gzip.open(path, "rb") as src, open(out, "wb") as dst:
        shutil.copyfileobj(src, dst)
    return str(out)


def _tilt_deg(ra: np.ndarray, rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(ra[:, 2] @ rb[:, 2], -1.0, 1.0))))


def dataflash_errors(bin_path: str) -> dict[str, tuple[float, float]]:
    """Roll / pitch rms (deg) of ATT and AHR2 against SIM, in flight."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(bin_path)
    d: dict[str, list] = {"ATT": [], "AHR2": [], "SIM": [], "CTUN": []}
    while (x := m.recv_match(type=list(d))) is not None:
        t = x.get_type()
        d[t].append((x.TimeUS * 1e-6, x.Alt) if t == "CTUN" else (x.TimeUS * 1e-6, x.Roll, x.Pitch))
    a = {k: np.array(v) for k, v in d.items()}
    ts = a["SIM"][:, 0]
    flying = np.interp(ts, a["CTUN"][:, 0], a["CTUN"][:, 1]) > 5.0
    out = {}
    for k in ("ATT", "AHR2"):
        err = [np.interp(ts, a[k][:, 0], a[k][:, c]) - a["SIM"][:, c] for c in (1, 2)]
        out[k] = tuple(float(np.sqrt(np.mean(e[flying] ** 2))) for e in err)
    return out


def rate_integration_drift(tlog_path: str, windows_s=(10, 20)) -> dict[int, dict[str, float]]:
    """Median tilt drift (deg) of attitude integrated from a true start over each window."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(tlog_path)
    att, sim = [], []
    while (x := m.recv_match(type=["ATTITUDE", "SIM_STATE"])) is not None:
        if x.get_type() == "ATTITUDE":
            att.append((x._timestamp, x.rollspeed, x.pitchspeed, x.yawspeed))
        else:
            sim.append((x._timestamp, x.roll, x.pitch, x.yaw, x.xgyro, x.ygyro, x.zgyro))
    att_a, sim_a = np.array(att), np.array(sim)
    rate_hz = 50
    out: dict[int, dict[str, float]] = {}
    for win in windows_s:
        n = win * rate_hz
        drift: dict[str, list[float]] = {"true rates": [], "ATTITUDE rates": []}
        for i0 in range(len(sim_a) // 5, len(sim_a) - n, 10 * rate_hz):
            for name, drifts in drift.items():
                r = rotation_ned_from_body(*sim_a[i0, 1:4])
                for i in range(i0 + 1, i0 + n):
                    dt = sim_a[i, 0] - sim_a[i - 1, 0]
                    if name == "true rates":
                        w = 0.5 * (sim_a[i, 4:7] + sim_a[i - 1, 4:7])
                    else:
                        j = min(int(np.searchsorted(att_a[:, 0], sim_a[i, 0])), len(att_a) - 1)
                        w = att_a[j, 1:4]
                    r = r @ rotations_from_vectors(w * dt)[0]
                drifts.append(_tilt_deg(r, rotation_ned_from_body(*sim_a[i0 + n - 1, 1:4])))
        out[win] = {k: float(np.median(v)) for k, v in drift.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data" / "sitl")
    args = ap.parse_args()
    flights = {"f1-shipped (streetnavd's estimate)": args.data / "f1-shipped",
               "F2 extnav_truth (perfect position)": args.data / "sysid" / "extnav_truth",
               "F3 extnav_truth_delayed (100 ms, 0.3 m)": args.data / "sysid" / "extnav_truth_delayed",
               "F1 gps_steps (GPS)": args.data / "sysid" / "gps_steps"}
    if not (args.data / "f1-shipped" / "dataflash.BIN.gz").is_file():
        print(f"SITL logs not found under {args.data}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        print("roll / pitch error in flight, rms deg (against SITL's SIM truth)")
        for name, folder in flights.items():
            e = dataflash_errors(_unpacked(folder / "dataflash.BIN.gz", tmp))
            print(f"  {name:42s} EKF3 (ATTITUDE) {e['ATT'][0]:.2f} / {e['ATT'][1]:.2f}   "
                  f"DCM (AHRS2) {e['AHR2'][0]:.2f} / {e['AHR2'][1]:.2f}")
        print("tilt drift of the attitude integrated from a true start, f1-shipped, median deg")
        for win, d in rate_integration_drift(_unpacked(args.data / "f1-shipped" / "mavlink.tlog.gz", tmp)).items():
            print(f"  {win:3d} s: SIM_STATE's true rates at 50 Hz {d['true rates']:.2f}, "
                  f"ATTITUDE's rates {d['ATTITUDE rates']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
