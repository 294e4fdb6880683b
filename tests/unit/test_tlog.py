"""The tlog writer: format (big-endian UNIX us + raw packet), signatures stripped, rotation, read back."""

from __future__ import annotations

import io
import itertools
import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from streetnavd.logs.tlog import TlogWriter, read_tlog, segment_path, strip_signature
from streetnavd.mavlink.connection import dialect_module

MAV = dialect_module()
T0 = 1_767_000_000.0  # a UNIX time (s)


class Clock:
    def __init__(self, t: float = T0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _mav(sysid=1, compid=191, key: bytes | None = None):
    m = MAV.MAVLink(io.BytesIO(), srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = 2
        m.signing.timestamp = 1
        m.signing.sign_outgoing = True
    return m


def _vpe(m, k: int):
    msg = MAV.MAVLink_vision_position_estimate_message(k * 50_000, 1.0 + k, -2.0 * k, -100.0, 0.01, -0.02, 0.5,
                                                       [0.25] + [0.0] * 20, 0)
    msg.pack(m)
    m.seq = (m.seq + 1) % 256
    return msg


def _setpoint(m, k: int):
    msg = MAV.MAVLink_set_position_target_local_ned_message(k, 1, 1, 1, 2503, 0, 0, 0, 3.0, 4.0, 0.0, 0, 0, 0,
                                                            0.75, 0)
    msg.pack(m)
    return msg


def test_records_are_big_endian_unix_microseconds_then_the_packet(tmp_path):
    clock = Clock()
    w = TlogWriter(tmp_path / "a.tlog", clock=clock)
    m = _mav()
    msg = _vpe(m, 1)
    w("out", msg)
    w.close()
    data = (tmp_path / "a.tlog").read_bytes()
    assert struct.unpack(">Q", data[:8])[0] == round(T0 * 1e6)
    assert data[8:] == bytes(msg.get_msgbuf())


def test_both_directions_read_back_with_pymavlink_in_order_with_their_times(tmp_path):
    clock = Clock()
    w = TlogWriter(tmp_path / "a.tlog", clock=clock)
    ours, autopilot = _mav(1, 191), _mav(1, 1)
    for k in range(20):
        clock.t = T0 + 0.05 * k
        w("out", _vpe(ours, k))
        hb = MAV.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
        hb.pack(autopilot)
        w("in", hb)
        if k % 3 == 0:
            w("out", _setpoint(ours, k))
    w.close()
    got = read_tlog(tmp_path / "a.tlog")
    assert len(got) == w.records == 20 + 20 + 7
    assert (w.records_in, w.records_out) == (20, 27)
    times = [t for t, _ in got]
    assert all(b > a for a, b in itertools.pairwise(times))
    vpes = [(t, m) for t, m in got if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert [round(m.x, 3) for _, m in vpes] == [1.0 + k for k in range(20)]
    assert vpes[5][0] == pytest.approx(T0 + 0.25, abs=1e-5)
    sps = [m for _, m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) == 7 and all(m.type_mask == 2503 and m.vx == 3.0 and m.yaw == 0.75 for m in sps)
    hbs = [m for _, m in got if m.get_type() == "HEARTBEAT"]
    assert all(m.get_srcComponent() == 1 and m.custom_mode == 4 for m in hbs)


def test_signatures_are_stripped_and_the_crc_recomputed(tmp_path):
    key = bytes(range(32))
    m = _mav(key=key)
    msg = _vpe(m, 3)
    signed = bytes(msg.get_msgbuf())
    assert signed[2] & 0x01 and len(signed) == 10 + signed[1] + 2 + 13
    clean = strip_signature(signed)
    assert clean is not None and not clean[2] & 0x01 and len(clean) == len(signed) - 13
    # pymavlink accepts the unsigned packet (a wrong CRC would come back as BAD_DATA).
    parsed = MAV.MAVLink(io.BytesIO()).decode(bytearray(clean))
    assert parsed.get_type() == "VISION_POSITION_ESTIMATE" and parsed.x == pytest.approx(4.0)
    w = TlogWriter(tmp_path / "s.tlog", clock=Clock())
    w("out", msg)
    setup = MAV.MAVLink_setup_signing_message(1, 1, key, 1)  # carries the key: never logged
    setup.pack(m)
    w("out", setup)
    w.close()
    data = (tmp_path / "s.tlog").read_bytes()
    assert key not in data and data[8:] == clean
    assert w.dropped == 1
    assert [m.get_type() for _, m in read_tlog(tmp_path / "s.tlog")] == ["VISION_POSITION_ESTIMATE"]


def test_unsigned_and_mavlink1_packets_pass_unchanged_unknown_signed_ones_are_dropped():
    m = _mav()
    plain = bytes(_vpe(m, 1).get_msgbuf())
    assert strip_signature(plain) == plain
    v1 = bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(9) + b"\x00\x00"
    assert strip_signature(v1) == v1
    unknown_signed = bytes([0xFD, 1, 0x01, 0, 0, 1, 1, 0xEE, 0xEE, 0xEE, 0, 0, 0]) + bytes(13)
    assert strip_signature(unknown_signed) is None


def test_timestamps_strictly_increase_when_the_clock_steps_back(tmp_path):
    clock = Clock()
    w = TlogWriter(tmp_path / "c.tlog", clock=clock)
    m = _mav()
    for t in (T0, T0 + 1.0, T0 - 30.0, T0 - 29.0, T0 + 1.0):
        clock.t = t
        w("out", _vpe(m, 0))
    w.close()
    times_us = [round(t * 1e6) for t, _ in read_tlog(tmp_path / "c.tlog")]
    assert times_us[0] == round(T0 * 1e6) and times_us[1] == round((T0 + 1) * 1e6)
    assert all(b > a for a, b in itertools.pairwise(times_us))
    assert times_us[2] - times_us[1] == 1


def test_rotation_by_size_keeps_every_record_in_order(tmp_path):
    clock = Clock()
    w = TlogWriter(tmp_path / "mavlink.tlog", max_bytes=2000, clock=clock)
    m = _mav()
    for k in range(100):
        clock.t = T0 + 0.01 * k
        w("out", _vpe(m, k))
    w.close()
    assert len(w.paths) >= 3
    assert all(2000 - 100 < p.stat().st_size <= 2000 for p in w.paths[:-1])  # full up to one record
    assert w.paths[:3] == [tmp_path / "mavlink.tlog", tmp_path / "mavlink-001.tlog", tmp_path / "mavlink-002.tlog"]
    assert segment_path(tmp_path / "mavlink.tlog", 12) == tmp_path / "mavlink-012.tlog"
    xs = []
    for p in w.paths:
        assert p.stat().st_size <= 2000
        xs += [round(msg.x) for _, msg in read_tlog(p)]
    assert xs == [1 + k for k in range(100)]


def test_a_write_error_disables_the_writer_without_raising(tmp_path):
    w = TlogWriter(tmp_path / "e.tlog", clock=Clock())

    class Broken(io.BytesIO):
        def write(self, b):
            raise OSError(28, "No space left on device")

    w._fh.close()
    w._fh = Broken()
    m = _mav()
    w("out", _vpe(m, 0))
    assert w.failed
    w("out", _vpe(m, 1))  # still quiet
    w.close()


def test_mavlogdump_reads_it(tmp_path):
    tool = Path(sys.executable).parent / "mavlogdump.py"
    if not tool.exists():
        pytest.skip("pymavlink's mavlogdump.py is not installed beside this Python")
    clock = Clock()
    w = TlogWriter(tmp_path / "d.tlog", clock=clock)
    m = _mav(key=bytes(32))
    for k in range(5):
        clock.t = T0 + k
        w("out", _vpe(m, k))
        w("out", _setpoint(m, k))
    w.close()
    r = subprocess.run([sys.executable, str(tool), "--types", "VISION_POSITION_ESTIMATE,SET_POSITION_TARGET_LOCAL_NED",
                        str(tmp_path / "d.tlog")], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 10
    assert sum("VISION_POSITION_ESTIMATE" in line for line in lines) == 5
    assert "type_mask : 2503" in lines[1]
    assert not math.isnan(float(lines[0].split("x : ")[1].split(",")[0]))
