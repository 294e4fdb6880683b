"""The logs directory (a folder per run, rotated CSV, pruning) and ``streetnavd plot`` on it."""

from __future__ import annotations

import io
import json
import math
import os

import numpy as np
import pytest

from streetnavd.cli import main
from streetnavd.core.guidance import Setpoint
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.core.navigator import NavResult
from streetnavd.logs.flightlog import TRACK_HEADER
from streetnavd.logs.logdir import (
    RotatingFlightLog,
    flight_dirs,
    new_flight_dir,
    prune,
    read_flight_rows,
    track_segments,
    write_flight_info,
)
from streetnavd.logs.tlog import TlogWriter
from streetnavd.mavlink.connection import dialect_module
from streetnavd.mission import ned_to_geodetic

ORIGIN = Origin(56.4690, 84.9480, 120.0)


def _result(k: int, north: float, east: float) -> NavResult:
    return NavResult(t_s=100.0 + 0.05 * k, mode="vo" if k % 10 else "landmark", waypoint_index=0, north_m=north,
                     east_m=east, down_m=-100.0, yaw_rad=0.1, cov_ne_m2=np.eye(2) * 0.5, reported_north_m=north,
                     reported_east_m=east, setpoint=Setpoint(5.0, 1.0, 0.0, 0.2), fix_applied=k % 10 == 0,
                     mission_complete=False, vo_ok=True, vo_reason=None, fix_reason=None)


def _mission() -> Mission:
    return Mission(name="logs-test", altitude_m=100.0, origin=ORIGIN,
                   waypoints=(Waypoint("a", 50.0, 10.0), Waypoint("b", 80.0, 40.0)))


def test_rotating_flight_log_segments_each_have_the_header_and_read_back_whole(tmp_path):
    log = RotatingFlightLog(tmp_path / "track.csv", max_bytes=3000)
    for k in range(200):
        log.write(_result(k, k * 0.5, k * 0.1), frame_ms=4.0, truth_ned=(k * 0.5 + 0.3, k * 0.1 - 0.4, -100.0))
    log.close()
    segs = track_segments(tmp_path)
    assert segs == log.segments and len(segs) >= 5
    assert segs[1].name == "track-001.csv"
    for seg in segs:
        assert seg.read_text().splitlines()[0] == ",".join(TRACK_HEADER)
        assert seg.with_name(seg.stem + ".diagnostics.csv").exists()
    rows = read_flight_rows(tmp_path)
    assert len(rows) == 200
    assert [r["north_m"] for r in rows] == pytest.approx([k * 0.5 for k in range(200)])
    assert rows[7]["truth_east_m"] == pytest.approx(0.7 - 0.4)
    assert rows[10]["mode"] == "landmark" and rows[10]["fix"] == 1.0


def test_new_flight_dirs_are_unique_and_pruning_keeps_the_newest_and_touches_nothing_else(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "notes.txt").write_text("mine")
    (logs / "flight-important").mkdir()  # not the daemon's name pattern: never deleted
    old = []
    for day in range(1, 6):
        d = logs / f"flight-202601{day:02d}-120000"
        d.mkdir()
        (d / "mavlink.tlog").write_bytes(b"x" * 1000)
        old.append(d)
    a = new_flight_dir(logs, now_unix_s=1_767_225_600.0, keep_flights=3)
    b = new_flight_dir(logs, now_unix_s=1_767_225_600.0, keep_flights=3)
    assert a.name == "flight-20260101-000000" and b.name == "flight-20260101-000000-1"
    names = [d.name for d in flight_dirs(logs)]
    assert len(names) == 3 and b.name in names
    assert (logs / "notes.txt").exists() and (logs / "flight-important").is_dir()
    # Size budget: 2500 bytes keeps the current run and the newest older run that fits.
    (b / "mavlink.tlog").write_bytes(b"y" * 1000)
    removed = prune(logs, keep=b, keep_flights=50, max_total_bytes=2500)
    assert b.is_dir() and removed and sum(1 for _ in flight_dirs(logs)) == 2


def test_flight_info_records_the_mission_and_both_clocks(tmp_path):
    path = write_flight_info(tmp_path, _mission(), {"mavlink_url": "udpout:127.0.0.1:14550"})
    info = json.loads(path.read_text())
    assert info["origin"] == {"lat_deg": 56.469, "lon_deg": 84.948, "alt_m": 120.0}
    assert [w["name"] for w in info["waypoints"]] == ["a", "b"]
    assert info["clock"]["unix_s"] > 1e9 and info["clock"]["monotonic_s"] > 0
    assert info["mavlink_url"] == "udpout:127.0.0.1:14550"


def test_plot_draws_figures_7_to_10_from_a_sim_log(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    log = RotatingFlightLog(tmp_path / "track.csv")
    for k in range(100):
        n, e = k * 0.5, 5 * math.sin(k / 20)
        log.write(_result(k, n + 0.2, e - 0.1), truth_ned=(n, e, -100.0))
    log.close()
    assert main(["plot", str(tmp_path), "--out", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert "truth from diagnostics" in out
    assert "rms_error_m=0.22" in out  # hypot(0.2, 0.1)
    for name in ("fig7_x", "fig8_y", "fig9_path", "fig10_error"):
        assert (tmp_path / "figs" / f"{name}.png").stat().st_size > 5000


def test_plot_takes_truth_from_the_tlog_of_a_daemon_run(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    mav = dialect_module()
    logs = tmp_path / "logs"
    run = new_flight_dir(logs)
    write_flight_info(run, _mission())
    info = json.loads((run / "flight.json").read_text())
    offset = info["clock"]["unix_s"] - info["clock"]["monotonic_s"]
    log = RotatingFlightLog(run / "track.csv")
    clock = {"t": 0.0}
    tlog = TlogWriter(run / "mavlink.tlog", clock=lambda: clock["t"])
    m = mav.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    for k in range(100):
        r = _result(k, k * 0.5 + 1.0, 0.0)  # 1 m ahead of truth in north
        log.write(r)
        lat, lon = ned_to_geodetic(k * 0.5, 0.0, ORIGIN)
        msg = mav.MAVLink_sim_state_message(1, 0, 0, 0, 0, 0, 0, 0, 0, 9.8, 0, 0, 0, lat, lon, 220.0, 0, 0, 10, 0, 0,
                                            round(lat * 1e7), round(lon * 1e7))
        msg.pack(m)
        clock["t"] = r.t_s + offset  # the tlog's UNIX time of the same moment
        tlog("in", msg)
    log.close()
    tlog.close()
    assert main(["plot", str(logs)]) == 0  # the logs directory: its newest run
    out = capsys.readouterr().out
    assert "truth from tlog" in out and "rms_error_m=1.00" in out
    assert (run / "plots" / "fig10_error.png").exists()


def test_plot_without_truth_says_so(tmp_path, capsys):
    log = RotatingFlightLog(tmp_path / "track.csv")
    for k in range(10):
        log.write(_result(k, k, 0.0))
    log.close()
    assert main(["plot", str(tmp_path)]) == 2
    assert "no truth" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "missing")]) == 2
    os.makedirs(tmp_path / "empty")
    assert main(["plot", str(tmp_path / "empty")]) == 2
