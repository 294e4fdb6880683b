"""The command line as a user runs it: exit codes, messages, outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from streetnavd.logs.recording import Recording


def _run(*args: str, cwd: Path | None = None, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "streetnavd", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, check=False)


def test_help_lists_the_commands():
    r = _run("--help")
    assert r.returncode == 0
    for cmd in ("sim", "run", "replay", "fake-autopilot", "mission", "world", "bench"):
        assert cmd in r.stdout


def test_no_command_is_a_usage_error():
    assert _run().returncode == 2


def test_mission_validate_good_and_bad(paper, tmp_path):
    good = _run("mission", "validate", str(paper.mission.source))
    assert good.returncode == 0, good.stderr
    assert "7 waypoints" in good.stdout and "7 landmarks" in good.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("altitude_m: 0\nwaypoints: []\n")
    r = _run("mission", "validate", str(bad))
    assert r.returncode == 2
    assert str(bad) in r.stderr
    assert "altitude_m: must be positive" in r.stderr and "waypoints: must not be empty" in r.stderr


def test_bad_camera_size_is_a_usage_error():
    r = _run("sim", "--camera", "300by300")
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr


@pytest.mark.slow
def test_bad_replay_latency_is_a_usage_error(tmp_path):
    for bad in ("fast", "nan", "inf", "-5000", "1e6"):
        r = _run("replay", str(tmp_path), "--camera-latency-ms", bad, "--out", str(tmp_path / "t.csv"))
        assert r.returncode == 2 and "must be auto or a number of ms in -1000..5000" in r.stderr, bad


@pytest.mark.slow
def test_bad_seeds_and_output_paths_are_usage_errors(tmp_path):
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    for args, says in ((("sim", "--seed", "-1"), "a seed is 0..4294967295"),
                       (("bench", "--seed", "x"), "not an integer"),
                       (("replay", str(tmp_path), "--out", str(tmp_path)), "is a directory"),
                       (("replay", str(tmp_path), "--out", str(a_file / "t.csv")), "is not a directory"),
                       (("sim", "--record", str(a_file)), "exists and is not a directory"),
                       (("fake-autopilot", "--duration-s", "-1"), "must be a positive number"),
                       (("mission", "show", "--timeout", "-1"), "must be a positive number")):
        r = _run(*args)
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


@pytest.mark.slow
def test_sim_flyover_writes_a_replayable_recording(flyover_2hz):
    # ``sim --flyover --record REC --frame-rate-hz 2 --report REPORT`` as a process (tests/unit/conftest.py;
    # test_replay_exit replays the same recording).
    r, out, report = flyover_2hz, flyover_2hz.record, flyover_2hz.report
    assert r.returncode == 0, r.stderr
    assert "flew 425 m" in r.stdout
    rec = Recording(out)
    data = json.loads(report.read_text())
    assert len(rec) == data["frames"] > 100
    assert data["path_length_m"] > 400
    assert (out / "contact_sheet.png").stat().st_size > 10_000
    frames = list(rec.frames())
    # The recorded aircraft flew the mission: it ends within a few metres of the last waypoint.
    last = rec.mission().waypoints[-1]
    end = frames[-1].truth
    assert abs(end.north_m - last.north_m) < 3.0 and abs(end.east_m - last.east_m) < 3.0
    # Telemetry is the autopilot's view: close to truth, not equal to it.
    errs = [abs(f.telemetry.alt_m - f.truth.alt_m) for f in frames]
    assert 0.0 < max(errs) < 5.0
