"""``streetnavd replay``'s exit status and report (FORMATS.md sections 5-6, issue 17 item 6).

0 once the whole recording is processed, passed or not (the report says which waypoints were
passed); a recording that ends over its last waypoint passes it; bad input exits 2 with a message.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from streetnavd.cli import main
from streetnavd.logs.recording import Recording

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flyover(flyover_2hz) -> Path:
    """A sim flyover at 2 Hz: the recorded aircraft flies the mission and stops over its last waypoint
    (``sim --flyover --record REC --frame-rate-hz 2``, shared with test_cli: tests/unit/conftest.py)."""
    assert flyover_2hz.returncode == 0, flyover_2hz.stderr
    return flyover_2hz.record


def _replay(rec: Path, tmp: Path, capsys) -> tuple[int, dict | None, str, str]:
    capsys.readouterr()
    report = tmp / "report.json"
    rc = main(["replay", str(rec), "--out", str(tmp / "track.csv"), "--report", str(report)])
    cap = capsys.readouterr()
    return rc, json.loads(report.read_text()) if report.exists() else None, cap.out, cap.err


def _cut(rec: Path, dst: Path, keep: int) -> Path:
    """A copy of the recording with only its first ``keep`` frames."""
    shutil.copytree(rec, dst)
    lines = (dst / "frames.csv").read_text().splitlines()
    (dst / "frames.csv").write_text("\n".join(lines[: keep + 1]) + "\n")
    return dst


def test_a_recording_that_ends_at_its_last_waypoint_exits_0_and_completes(flyover, tmp_path, capsys):
    rec = Recording(flyover)
    names = [w.name for w in rec.mission().waypoints]
    last = rec.mission().waypoints[-1]
    end = list(rec.frames())[-1].truth
    assert math.hypot(end.north_m - last.north_m, end.east_m - last.east_m) < 3.0  # it does end there
    rc, rep, out, err = _replay(flyover, tmp_path, capsys)
    assert rc == 0, err
    assert rep["frames"] == len(rec)
    assert rep["mission_complete"] is True
    assert rep["waypoints_passed"] == names
    assert rep["waypoints_total"] == len(names)
    # The last one is passed at the end of the recording (its closest approach is then known), and says so.
    at_end = rep["waypoint_at_end"]
    assert at_end["name"] == names[-1] and at_end["passed"] is True
    assert at_end["closest_approach_m"] < 20.0
    assert f"waypoints passed: {len(names)} of {len(names)} (mission complete)" in out
    assert f"{names[-1]} passed at the end of the recording" in out


def test_a_recording_cut_between_waypoints_exits_0_and_says_what_was_not_passed(flyover, tmp_path, capsys):
    rec = Recording(flyover)
    wps = rec.mission().waypoints
    frames = list(rec.frames())
    # Cut where the aircraft is far (> 2 thr1) from every waypoint, past the middle of the flight.
    far = [f.index for f in frames[len(frames) // 2:]
           if min(math.hypot(f.truth.north_m - w.north_m, f.truth.east_m - w.east_m) for w in wps) > 40.0]
    assert far, "no frame far from every waypoint"
    cut = _cut(flyover, tmp_path / "cut", far[0] + 1)
    rc, rep, out, err = _replay(cut, tmp_path, capsys)
    assert rc == 0, err
    assert rep["frames"] == far[0] + 1
    assert rep["mission_complete"] is False
    passed = rep["waypoints_passed"]
    assert 0 < len(passed) < len(wps)
    assert passed == [w.name for w in wps[: len(passed)]]  # in order, none skipped
    at_end = rep["waypoint_at_end"]
    assert at_end["name"] == wps[len(passed)].name and at_end["passed"] is False
    assert at_end["final_distance_m"] > 20.0
    assert f"waypoints passed: {len(passed)} of {len(wps)};" in out
    assert f"the recording ended on the way to {at_end['name']}" in out


def test_a_broken_recording_exits_2_with_a_message(flyover, tmp_path, capsys):
    # A frame that cannot be read, part way through: the message names the file and the frame.
    broken = _cut(flyover, tmp_path / "broken", 12)
    row = (broken / "frames.csv").read_text().splitlines()[8]
    bad = broken / row.split(",", 1)[1]
    bad.write_bytes(b"not a png")
    rc, rep, _, err = _replay(broken, tmp_path, capsys)
    assert rc == 2 and rep is None
    assert str(bad) in err and "not a readable image" in err and "stopped at frame 8 of 12" in err
    assert "Traceback" not in err
    # Not a recording at all.
    (tmp_path / "empty").mkdir()
    rc, _, _, err = _replay(tmp_path / "empty", tmp_path, capsys)
    assert rc == 2 and "frames.csv missing" in err
