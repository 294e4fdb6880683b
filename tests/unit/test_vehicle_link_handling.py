"""VehicleLink folds messages into its state: only the autopilot component's telemetry counts;
ALTITUDE stands in for GLOBAL_POSITION_INT (PX4 without a global position)."""

from __future__ import annotations

import math

import pytest

from streetnavd.mavlink.connection import dialect_module
from streetnavd.onboard.vehicle_link import VehicleLink


@pytest.fixture
def link():
    lk = VehicleLink("udpin:127.0.0.1:0")
    yield lk
    lk.conn.close()


def _msg(component: int, build):
    d = dialect_module()
    mav = d.MAVLink(None, srcSystem=1, srcComponent=component)
    msg = build(mav)
    msg.pack(mav)  # sets the header (source system and component)
    return msg


def _attitude(component, t_ms, roll):
    return _msg(component, lambda m: m.attitude_encode(t_ms, roll, 0.0, 0.0, 0.0, 0.0, 0.0))


def _gpi(component, rel_alt_m):
    return _msg(component, lambda m: m.global_position_int_encode(0, 0, 0, 0, round(rel_alt_m * 1000), 0, 0, 0, 0))


def _altitude(component, rel_alt_m):
    return _msg(component, lambda m: m.altitude_encode(0, 0.0, 0.0, 0.0, rel_alt_m, 0.0, 0.0))


def test_a_gimbals_attitude_and_height_are_ignored(link):
    link._handle(_attitude(1, 1000, 0.10), 1.0)
    link._handle(_attitude(154, 1010, 0.90), 1.01)  # MAV_COMP_ID_GIMBAL on the same system id
    link._handle(_gpi(1, 50.0), 1.02)
    link._handle(_gpi(154, 3.0), 1.03)
    assert link.attitude_at(1.0).roll_rad == pytest.approx(0.10)
    assert len(link._attitude) == 1
    assert link.state.alt_m == pytest.approx(50.0)
    assert link.state.foreign_component == 2


def test_altitude_is_followed_while_global_position_int_is_missing(link):
    for k, alt in enumerate((0.2, 30.0, 80.0)):  # PX4 climbing before its global position is valid
        link._handle(_altitude(1, alt), 1.0 + k)
        assert link.state.alt_m == pytest.approx(alt)
    link._handle(_gpi(1, 81.0), 4.0)
    link._handle(_altitude(1, 79.0), 4.5)  # GLOBAL_POSITION_INT is fresh: it wins
    assert link.state.alt_m == pytest.approx(81.0)
    link._handle(_altitude(1, 78.0), 5.6)  # ... until it has been gone for a second
    assert link.state.alt_m == pytest.approx(78.0) and link.state.alt_t_s == 5.6


def test_console_text_between_frames_is_counted_as_noise_not_lost_frames():
    """ArduPilot SITL writes its boot text on SERIAL0, the daemon's port (23 BAD_DATA on every SITL
    flight, docs/sitl-forensics.md): bytes outside any frame are counted apart (bad_prefix), and
    the frames around them still arrive."""
    import socket

    rx = VehicleLink("udpin:127.0.0.1:0")
    try:
        port = rx.conn.port.getsockname()[1]
        d = dialect_module()
        mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.heartbeat_encode(2, 3, 0, 4, 3).pack(mav)
        text = b"Init ArduCopter V4.7.0-dev\nFree RAM: 131072\n"
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(text + hb, ("127.0.0.1", port))
        tx.close()
        got = []
        for _ in range(50):
            got += [m.get_type() for m in rx.poll(0.0)]
            if "HEARTBEAT" in got:
                break
        assert "HEARTBEAT" in got
        # (a datagram's leading text is one BAD_DATA here; a TCP stream gives one per <= 8 bytes)
        assert rx.state.bad_prefix == rx.state.bad_data >= 1
        assert rx.state.signature_rejections == 0
    finally:
        rx.conn.close()


def test_odometry_carries_the_velocity_in_the_body_frame_of_its_attitude():
    """ODOMETRY (frame LOCAL_FRD 20, child BODY_FRD 12) with the estimate's velocity: rotated back
    by the message's own attitude, as ArduPilot's handle_odometry does, it is the NED velocity."""
    import numpy as np

    from streetnavd.core.geometry import rotation_ned_from_body

    rx = VehicleLink("udpin:127.0.0.1:0")
    port = rx.conn.port.getsockname()[1]
    tx = VehicleLink(f"udpout:127.0.0.1:{port}", estimate="odometry")
    try:
        roll, pitch, yaw = 0.3, -0.2, 2.0
        tx.send_estimate(1_000_000, 10.0, -5.0, -100.0, roll, pitch, yaw, np.eye(2), velocity_ned_m_s=(6.0, -8.0, 0.0))
        tx.send_estimate(1_050_000, 10.0, -5.0, -100.0, roll, pitch, yaw, np.eye(2))  # no velocity: NaN
        got = []
        for _ in range(100):
            got += [m for m in rx.poll(0.0) if m.get_type() == "ODOMETRY"]
            if len(got) == 2:
                break
        assert len(got) == 2 and got[0].frame_id == 20 and got[0].child_frame_id == 12
        v_ned = rotation_ned_from_body(roll, pitch, yaw) @ np.array([got[0].vx, got[0].vy, got[0].vz])
        assert v_ned == pytest.approx([6.0, -8.0, 0.0], abs=1e-4)
        assert all(math.isnan(v) for v in (got[1].vx, got[1].vy, got[1].vz))
    finally:
        rx.conn.close()
        tx.close()


def test_the_pose_covariance_tells_the_ekf_at_least_the_error_floor():
    """ArduPilot fuses our position with posErr = cbrt(c0^2 + c6^2 + c11^2) (floored by
    VISO_POS_M_NSE): the horizontal variances are raised until posErr reaches the floor, and left
    alone above it."""
    import numpy as np

    from streetnavd.onboard.vehicle_link import pose_covariance

    def pos_err(c):
        return math.cbrt(c[0] ** 2 + c[6] ** 2 + c[11] ** 2)

    low = pose_covariance(np.eye(2) * 0.25, 1.0, 0.05, error_floor_m=4.0)
    assert pos_err(low) == pytest.approx(4.0) and low[0] == low[6] > 0.25 and low[11] == 1.0
    high = pose_covariance(np.eye(2) * 40.0, 1.0, 0.05, error_floor_m=4.0)
    assert high[0] == high[6] == 40.0  # already more uncertain than the floor
    raw = pose_covariance(np.diag([0.2, 0.3]), 1.0, 0.05)
    diagonal = (raw[0], raw[6], raw[11], raw[15], raw[18], raw[20])
    assert diagonal == pytest.approx((0.2, 0.3, 1.0, 0.0025, 0.0025, 0.0025))


def _lpn(component, t_ms, n, e, d, vn, ve):
    return _msg(component, lambda m: m.local_position_ned_encode(t_ms, n, e, d, vn, ve, 0.0))


def test_the_ekf_position_is_kept_with_its_velocity_on_the_daemons_clock(link):
    """LOCAL_POSITION_NED is stamped like ATTITUDE: its time_boot_ms on our clock (the hold target
    pairs it with the estimate's exposure time, streetnavd.onboard.hold_target)."""
    link._handle(_attitude(1, 5000, 0.0), 105.02)  # boot 5.000 s arrives at 105.02 s: offset 100.02 s
    link._handle(_lpn(1, 5100, 12.0, -3.0, -99.0, 1.5, -0.5), 105.13)
    ekf = link.state.ekf_position
    assert ekf.t_s == pytest.approx(105.12)  # 5.1 s on the boot clock, the link's latency taken out
    got = (ekf.north_m, ekf.east_m, ekf.down_m, ekf.vn_m_s, ekf.ve_m_s)
    assert got == pytest.approx((12.0, -3.0, -99.0, 1.5, -0.5))
    assert link.state.local_position_ned == pytest.approx((12.0, -3.0, -99.0))


def test_a_hold_goes_out_as_position_and_yaw_in_local_ned():
    from streetnavd.mavlink.constants import TYPE_MASK_POSITION_YAW

    rx = VehicleLink("udpin:127.0.0.1:0")
    tx = VehicleLink(f"udpout:127.0.0.1:{rx.conn.port.getsockname()[1]}")
    try:
        tx.send_position_target(12.5, -3.0, -100.0, 0.7, 1234)
        got = []
        for _ in range(100):
            got += [m for m in rx.poll(0.0) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
            if got:
                break
        m = got[0]
        assert m.type_mask == TYPE_MASK_POSITION_YAW == 2552 and m.coordinate_frame == 1
        assert (m.x, m.y, m.z, m.yaw) == pytest.approx((12.5, -3.0, -100.0, 0.7))
        assert tx.sent["SET_POSITION_TARGET_LOCAL_NED"] == 1
    finally:
        rx.conn.close()
        tx.close()
