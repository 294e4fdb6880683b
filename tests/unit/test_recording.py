"""Recorded-flight format: what the writer writes the reader reads back, CSV or tlog telemetry."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.errors import InputError
from streetnavd.logs.recording import Recording, RecordingWriter, Telemetry, TelemetrySample


def _write_small(tmp_path: Path, camera: CameraModel, mission=None) -> Path:
    out = tmp_path / "rec"
    rng = np.random.default_rng(0)
    with RecordingWriter(out, camera, mission) as w:
        for k in range(5):
            t = 10.0 + 0.1 * k
            w.add_frame(t, rng.integers(0, 255, (camera.height_px, camera.width_px), dtype=np.uint8))
            w.add_truth(t, Pose(k * 1.0, -k * 0.5, -100.0, 0.01 * k, -0.02, 3.1 + 0.02 * k))
        for k in range(21):  # telemetry at 40 Hz on its own clock, yaw crossing +-pi
            t = 9.99 + 0.025 * k
            yaw = math.remainder(3.12 + 0.01 * k, 2 * math.pi)
            w.add_telemetry(TelemetrySample(t, 0.01 * k, -0.02, yaw, 100.0 + 0.1 * k))
    return out


def test_round_trip(tmp_path, paper):
    cam = CameraModel.default(64, 48, dist=(-0.1, 0.01, 0.0, 0.0, 0.0))
    out = _write_small(tmp_path, cam, paper.mission)
    rec = Recording(out)
    assert len(rec) == 5
    assert rec.camera == cam
    frames = list(rec.frames())
    assert [f.t_s for f in frames] == pytest.approx([10.0, 10.1, 10.2, 10.3, 10.4])
    assert frames[2].image().shape == (48, 64)
    assert frames[3].truth.north_m == pytest.approx(3.0)
    mission = rec.mission()
    assert [w.name for w in mission.waypoints] == [w.name for w in paper.mission.waypoints]
    assert np.array_equal(mission.waypoints[0].landmark.template, paper.mission.waypoints[0].landmark.template)


def test_a_rolling_shutter_recording_keeps_the_readout_and_the_rates_the_navigator_was_given(tmp_path):
    """camera.yaml's rolling_shutter_ms and rates.csv: a replay gives the navigator what the
    daemon gave it; without rates.csv the rates come from the attitude (roll 0.4 rad/s here)."""
    import dataclasses

    cam = dataclasses.replace(CameraModel.default(32, 32), readout_s=0.02)
    out = tmp_path / "rec"
    with RecordingWriter(out, cam, with_truth=False) as w:
        for k in range(5):
            t = 10.0 + 0.1 * k
            w.add_frame(t, np.zeros((32, 32), np.uint8))
            w.add_rates(t, (0.1 * k, -0.2, 0.3))
        for k in range(21):
            w.add_telemetry(TelemetrySample(9.99 + 0.025 * k, 0.01 * k, -0.02, 0.5, 100.0))
    rec = Recording(out)
    assert rec.camera.readout_s == pytest.approx(0.02)
    assert [f.body_rates_rad_s for f in rec.frames()][3] == pytest.approx((0.3, -0.2, 0.3))
    (out / "rates.csv").unlink()
    p, q, r = list(Recording(out).frames())[2].body_rates_rad_s
    assert p == pytest.approx(0.4, abs=1e-6) and abs(q) < 0.01 and abs(r) < 0.01
    # A global shutter: no rates, whatever the files hold.
    with RecordingWriter(tmp_path / "g", CameraModel.default(32, 32), with_truth=False) as w:
        w.add_frame(1.0, np.zeros((32, 32), np.uint8))
        w.add_telemetry(TelemetrySample(1.0, 0.0, 0.0, 0.0, 100.0))
    assert next(iter(Recording(tmp_path / "g").frames())).body_rates_rad_s is None


def test_telemetry_is_interpolated_to_frame_times_with_yaw_unwrapped(tmp_path):
    out = _write_small(tmp_path, CameraModel.default(32, 32))
    frames = list(Recording(out).frames())
    # t = 10.2 lies between samples 8 (10.19) and 9 (10.215): yaw 3.12 + 0.01 * 8.4 = 3.204 -> wrapped.
    tel = frames[2].telemetry
    assert tel.yaw_rad == pytest.approx(math.remainder(3.12 + 0.084, 2 * math.pi), abs=1e-9)
    assert tel.yaw_rad < 0  # past +pi, not averaged through zero
    assert tel.alt_m == pytest.approx(100.84, abs=1e-9)
    assert tel.roll_rad == pytest.approx(0.084, abs=1e-9)


def _tlog(path: Path, rows: list[tuple[float, object]]) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as fh:
        for t, msg in rows:
            buf = msg.pack(m)
            m.seq = (m.seq + 1) % 256
            fh.write(struct.pack(">Q", round(t * 1e6)) + buf)


def test_tlog_telemetry(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    rows = []
    for k in range(10):
        t = 1_700_000_000.0 + 0.1 * k
        rows.append((t, mav.MAVLink_attitude_message(k * 100, 0.01 * k, -0.01 * k, 1.0 + 0.05 * k, 0, 0, 0)))
        rows.append((t + 0.05, mav.MAVLink_global_position_int_message(
            k * 100 + 50, 0, 0, 0, round((99.0 + 0.2 * k) * 1000), 0, 0, 0, 0)))
    path = tmp_path / "flight.tlog"
    _tlog(path, rows)
    tel = Telemetry.from_tlog(path)
    s = tel.at(1_700_000_000.3)
    assert s.roll_rad == pytest.approx(0.03, abs=1e-6)
    assert s.yaw_rad == pytest.approx(1.15, abs=1e-6)
    # Altitude samples are 50 ms after the attitude ones: interpolated between k=2 (99.4) and k=3 (99.6).
    assert s.alt_m == pytest.approx(99.5, abs=1e-3)


def test_tlog_without_attitude_is_a_clear_error(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    path = tmp_path / "empty.tlog"
    _tlog(path, [(1.0, mav.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3))])
    with pytest.raises(InputError, match="needs ATTITUDE"):
        Telemetry.from_tlog(path)


@pytest.mark.parametrize(("content", "message"), [
    ("time,file\n1,a.png\n", "header must be"),
    ("t_s,file\n2,a.png\n1,b.png\n", "must increase"),
    ("t_s,file\nabc,a.png\n", "not a number"),
    ("t_s,file\n", "no frames"),
])
def test_bad_frames_csv(tmp_path, content, message):
    out = _write_small(tmp_path, CameraModel.default(32, 32))
    (out / "frames.csv").write_text(content)
    with pytest.raises(InputError, match=message):
        Recording(out)


def test_not_a_recording(tmp_path):
    with pytest.raises(InputError, match=r"frames\.csv missing"):
        Recording(tmp_path)


def test_the_take_off_template_is_copied_beside_the_mission(tmp_path, paper):
    assert paper.mission.start_landmark is not None
    out = _write_small(tmp_path, CameraModel.default(32, 32), paper.mission)
    mission = Recording(out).mission()
    # The recording stands alone: its templates live in it, not where the mission came from.
    assert mission.start_landmark is not None
    assert mission.start_landmark.template_path.parent == (out / "landmarks").resolve()
    assert np.array_equal(mission.start_landmark.template, paper.mission.start_landmark.template)
    assert len(list((out / "landmarks").iterdir())) == paper.mission.landmark_count + 1


def test_a_new_recording_replaces_the_old_ones_frames(tmp_path):
    cam = CameraModel.default(32, 32)
    out = tmp_path / "rec"
    with RecordingWriter(out, cam, with_truth=False) as w:
        for k in range(12):
            w.add_frame(1.0 + 0.1 * k, np.full((32, 32), k, np.uint8))
    out = _write_small(tmp_path, cam)  # 5 frames into the same directory
    assert len(list((out / "frames").iterdir())) == 5 == len(Recording(out))


def test_frames_of_another_size_than_camera_yaml_are_a_clear_error(tmp_path):
    out = _write_small(tmp_path, CameraModel.default(32, 32))
    (out / "camera.yaml").write_text((out / "camera.yaml").read_text().replace("width: 32", "width: 64"))
    frame = next(iter(Recording(out).frames()))
    with pytest.raises(InputError, match=r"32x32 px, but camera\.yaml says 64x32"):
        frame.image()
