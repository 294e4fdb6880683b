"""Shared fixtures for tests that talk MAVLink to the fake autopilot over loopback UDP.

Two ways to run it:

- :class:`Lockstep` keeps an in-process :class:`FakeAutopilot` and a pymavlink client in one thread
  and advances vehicle time only when the test says so. Every message the client sends is handled
  before time moves on, so the tests are deterministic and run faster than real time.
- :func:`fake_process` starts ``streetnavd fake-autopilot`` as its own process (for MAVSDK and
  MAVProxy, which keep their own wall-clock timeouts), on free loopback ports, and stops it with
  SIGTERM. :class:`EstimateFeeder` plays the companion computer on a second link: it sets the EKF
  origin and streams VISION_POSITION_ESTIMATE made from the SIM_STATE truth it receives.

Every wait is bounded; only 127.0.0.1 is used.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from streetnavd.mavlink.connection import dialect_module, open_link
from streetnavd.sim.autopilot_ekf import GeoOrigin
from streetnavd.sim.fake_autopilot import FakeAutopilot, FakeAutopilotConfig

MAV = dialect_module()
ORIGIN = GeoOrigin(56.4690, 84.9480, 120.0)
GCS_SYSID, GCS_COMPID = 255, 190
COMPANION_SYSID, COMPANION_COMPID = 1, 197


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(autouse=True)
def _plain_structlog() -> Iterator[None]:
    """Start each test from structlog's defaults.

    ``streetnavd.cli.main`` (called in-process by CLI tests) configures structlog to print to the
    ``sys.stderr`` of that moment, which under pytest is a capture stream closed after the test;
    later log calls from the fake autopilot would then fail on a closed file.
    """
    import structlog

    structlog.reset_defaults()
    yield
    structlog.reset_defaults()


# ====================================================================== in-process, lockstep


@dataclass
class Lockstep:
    """An in-process fake autopilot on ``udpin:127.0.0.1:0`` and one pymavlink client, in lockstep."""

    ap: FakeAutopilot
    client: object
    dt_s: float = 0.01
    received: list = field(default_factory=list)
    #: Raw datagrams as they arrived at the client (for decode checks).
    raw: list = field(default_factory=list)
    #: ``wait_for`` looks at messages from here on: the reply to the last ``send`` and later ones.
    cursor: int = 0

    @property
    def t_s(self) -> float:
        return self.ap.t_s

    def _seen(self) -> int:
        """Messages the fake's link has taken in (handled, dropped or rejected)."""
        c = self.ap.counters()
        return c["link_received"] + c["link_dropped_in"] + c["link_signature_rejected"] + c["link_bad_data"]

    def send(self, name: str, *args, **kwargs) -> None:
        """Send ``<name>_send(...)`` from the client and let the fake take it in before time moves on."""
        before = self._seen()
        self._drain()
        self.cursor = len(self.received)
        getattr(self.client.mav, f"{name}_send")(*args, **kwargs)
        end = time.monotonic() + 2.0
        while self._seen() <= before:
            if time.monotonic() > end:
                raise TimeoutError(f"the fake autopilot did not receive {name}")
            self.ap.poll()
            self._drain()
        self._drain()

    def _drain(self) -> list:
        got = []
        while True:
            msg = self.client.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                self.received.append(msg)
                continue
            self.raw.append(bytes(msg.get_msgbuf()))
            self.received.append(msg)
            got.append(msg)
        return got

    def run(self, duration_s: float, each: Callable[[], None] | None = None) -> list:
        """Advance vehicle time by ``duration_s`` in ``dt_s`` ticks; returns client messages of that span."""
        start = len(self.received)
        n = round(duration_s / self.dt_s)
        for _ in range(n):
            if each is not None:
                each()
            self.ap.advance(self.dt_s)
            self.ap.poll()
            self._drain()
        # Loopback UDP delivers within sendto(), so what the fake sent is already readable.
        self.cursor = len(self.received)
        return self.received[start:]

    def collect(self, duration_s: float, each: Callable[[], None] | None = None) -> list:
        """Messages since the last ``send`` (its replies included) plus those of ``duration_s`` more."""
        start = self.cursor
        self.run(duration_s, each)
        return self.received[start:]

    def _run_quiet(self, duration_s: float, each: Callable[[], None] | None) -> None:
        cursor = self.cursor
        self.run(duration_s, each)
        self.cursor = cursor

    def wait_for(self, mtype: str, cond: Callable | None = None, timeout_s: float = 5.0,
                 each: Callable[[], None] | None = None):
        """The first client message of ``mtype`` (matching ``cond``) since the last ``send``/``run``/match,
        running vehicle time until it comes; bounded in vehicle time."""
        n = round(timeout_s / self.dt_s)
        scanned = self.cursor
        for i in range(n + 1):
            for idx in range(scanned, len(self.received)):
                msg = self.received[idx]
                if msg.get_type() == mtype and (cond is None or cond(msg)):
                    self.cursor = idx + 1
                    return msg
            scanned = len(self.received)
            if i < n:
                self._run_quiet(self.dt_s, each)
        raise TimeoutError(f"no {mtype} within {timeout_s} s of vehicle time")

    def command(self, command: int, *params: float, timeout_s: float = 2.0):
        """COMMAND_LONG to the autopilot; returns its COMMAND_ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.send("command_long", 1, 1, command, 0, *p)
        return self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s)

    def set_origin(self, origin: GeoOrigin = ORIGIN) -> None:
        self.send("set_gps_global_origin", 1, round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7),
                  round(origin.alt_m * 1000))

    def feed_truth(self, noise: Callable[[], tuple[float, float, float]] | None = None, reset_counter: int = 0):
        """A callable for ``run(each=...)`` that sends a VISION_POSITION_ESTIMATE from truth."""

        def each() -> None:
            p = self.ap.truth().pose
            dn, de, dd = noise() if noise else (0.0, 0.0, 0.0)
            self.client.mav.vision_position_estimate_send(
                int(self.ap.t_s * 1e6), p.north_m + dn, p.east_m + de, p.down_m + dd, 0.0, 0.0, p.yaw_rad,
                [float("nan")] + [0.0] * 20, reset_counter)

        return each

    def stream_estimates(self, rate_hz: float = 20.0, **kwargs) -> Callable[[], None]:
        """``each`` callable sending estimates from truth at ``rate_hz`` of vehicle time."""
        feed = self.feed_truth(**kwargs)
        period = 1.0 / rate_hz
        state = {"next": 0.0}

        def each() -> None:
            if self.ap.t_s + 1e-9 >= state["next"]:
                state["next"] = self.ap.t_s + period
                feed()

        return each

    def ready_to_fly(self, estimates: Callable[[], None] | None = None) -> Callable[[], None]:
        """Origin + a second of estimates, GUIDED, armed. Returns the estimate stream to keep using."""
        each = estimates or self.stream_estimates()
        self.set_origin()
        self.run(1.0, each)
        ack = self.command(176, 1, 4)
        assert ack.result == 0, ack
        ack = self.command(400, 1)
        assert ack.result == 0, ack
        return each

    def take_off(self, alt_m: float, each: Callable[[], None]) -> None:
        ack = self.command(22, 0, 0, 0, 0, 0, 0, alt_m)
        assert ack.result == 0, ack
        for _ in range(round(60.0 / 0.5)):
            self.run(0.5, each)
            if -self.ap.truth().pose.down_m > alt_m - 0.3 and abs(self.ap.truth().velocity_ned_m_s[2]) < 0.2:
                return
        raise TimeoutError("takeoff did not reach its altitude in 60 s of vehicle time")


@pytest.fixture
def lockstep_factory() -> Iterator[Callable[..., Lockstep]]:
    """Make a :class:`Lockstep` (``config``, ``signing_key``, ``require_signing``, ``client_key``)."""
    made: list[Lockstep] = []

    def make(config: FakeAutopilotConfig | None = None, signing_key: bytes | None = None,
             require_signing: bool = False, client_key: bytes | None = None) -> Lockstep:
        ap = FakeAutopilot(config or FakeAutopilotConfig.ideal(), links=["udpin:127.0.0.1:0"],
                           signing_key=signing_key, require_signing=require_signing)
        port = ap.link_ports()[0]
        client = open_link(f"udpout:127.0.0.1:{port}", GCS_SYSID, GCS_COMPID)
        if client_key is not None:
            from streetnavd.mavlink.signing import setup_link_signing

            setup_link_signing(client, client_key, require_signing=False, link_id=3)
        ls = Lockstep(ap, client)
        made.append(ls)
        # The fake answers whoever sent last: say hello so it knows where the client is.
        client.mav.heartbeat_send(6, 8, 0, 0, 0)
        ls.run(0.05)
        return ls

    yield make
    for ls in made:
        ls.client.close()
        ls.ap.close()


@pytest.fixture
def lockstep(lockstep_factory) -> Lockstep:
    return lockstep_factory()


# ====================================================================== as a process


@dataclass
class FakeProcess:
    proc: subprocess.Popen
    ports: list[int]
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def wait_heartbeat(port: int, timeout_s: float = 15.0, sysid: int = GCS_SYSID) -> None:
    """Block until the fake on udpin ``port`` answers with a HEARTBEAT (it is up)."""
    conn = open_link(f"udpout:127.0.0.1:{port}", sysid, 191)
    try:
        end = time.monotonic() + timeout_s
        next_hb = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_hb:
                conn.mav.heartbeat_send(18, 8, 0, 0, 0)
                next_hb = time.monotonic() + 0.2
            msg = conn.recv_msg()
            if msg is not None and msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                return
            if msg is None:
                time.sleep(0.01)
        raise TimeoutError(f"no heartbeat from the fake autopilot on port {port} within {timeout_s} s")
    finally:
        conn.close()


@contextlib.contextmanager
def fake_process(tmp_path: Path, n_links: int = 1, extra_args: tuple[str, ...] = (),
                 wait: bool = True) -> Iterator[FakeProcess]:
    """``streetnavd fake-autopilot`` on ``n_links`` free udpin ports; SIGTERM (then kill) on exit."""
    ports = [free_udp_port() for _ in range(n_links)]
    args = [sys.executable, "-m", "streetnavd", "fake-autopilot"]
    for p in ports:
        args += ["--listen", f"udpin:127.0.0.1:{p}"]
    args += list(extra_args)
    log_path = tmp_path / f"fake-autopilot-{ports[0]}.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(args, stdout=log_file, stderr=subprocess.STDOUT, cwd=tmp_path,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    fp = FakeProcess(proc, ports, log_path)
    try:
        if wait:
            wait_heartbeat(ports[-1])
        yield fp
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


class EstimateFeeder:
    """A companion computer on its own link: origin, heartbeats, and estimates from SIM_STATE truth."""

    def __init__(self, port: int, rate_hz: float = 20.0, origin: GeoOrigin = ORIGIN):
        self.port = port
        self.rate_hz = rate_hz
        self.origin = origin
        self.stop = threading.Event()
        self.origin_confirmed = threading.Event()
        self.estimates_sent = 0
        self.last_truth_ned: tuple[float, float, float] | None = None
        self._thread = threading.Thread(target=self._run, name="estimate-feeder", daemon=True)

    def __enter__(self) -> EstimateFeeder:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        conn = open_link(f"udpout:127.0.0.1:{self.port}", COMPANION_SYSID, COMPANION_COMPID)
        try:
            next_hb = next_est = 0.0
            while not self.stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    conn.mav.heartbeat_send(18, 8, 0, 0, 0)
                    if not self.origin_confirmed.is_set():
                        o = self.origin
                        conn.mav.set_gps_global_origin_send(1, round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                                            round(o.alt_m * 1000))
                    next_hb = now + 0.5
                msg = conn.recv_msg()
                if msg is not None:
                    mtype = msg.get_type()
                    if mtype == "GPS_GLOBAL_ORIGIN":
                        self.origin_confirmed.set()
                    elif mtype == "SIM_STATE":
                        self.last_truth_ned = self.origin.to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
                    continue
                if self.last_truth_ned is not None and now >= next_est:
                    n, e, d = self.last_truth_ned
                    conn.mav.vision_position_estimate_send(int(now * 1e6), n, e, d, 0.0, 0.0, 0.0)
                    self.estimates_sent += 1
                    next_est = now + 1.0 / self.rate_hz
                time.sleep(0.002)
        finally:
            conn.close()


#: The MAVLink 2 signing key of :func:`yaw_source_6_signed_flight` (test_signing_daemon's ``KEY``).
SIGNED_FLIGHT_KEY_PASSPHRASE = "daemon and autopilot share this"
#: The xdist group of the tests that use :func:`yaw_source_6_signed_flight`: on one worker, flown once.
SIGNED_FLIGHT_GROUP = "flight_yaw_source_6_signed"


@pytest.fixture(scope="session")
def yaw_source_6_signed_flight(paper, tmp_path_factory):
    """The paper mission (seed 0) with the autopilot taking its heading from our estimates
    (EK3_SRC1_YAW=6) and MAVLink 2 signing on both ends, flown once for two tests: the heading one
    (test_closed_loop) and the signed-traffic one (test_signing_daemon), which each flew a flight of
    its own before (the second a 1-waypoint mission). Signing leaves the flight as it was: the
    report's rms, max, heading error and frame count were the same to the last digit with and
    without it (0.9009 m, 1.7003 m, 0.087 deg, 2452). Both tests are in ``SIGNED_FLIGHT_GROUP``."""
    from streetnavd.mavlink.signing import key_from_passphrase
    from streetnavd.sim.closed_loop import SimOptions, run_simulation

    out = tmp_path_factory.mktemp("yaw_source_6_signed")
    res = run_simulation(paper, SimOptions(seed=0, autopilot_params={"EK3_SRC1_YAW": 6}, log_dir=out / "log",
                                           signing_key=key_from_passphrase(SIGNED_FLIGHT_KEY_PASSPHRASE)))
    return res, out


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, step_s: float = 0.05) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(step_s)
    raise TimeoutError(f"{what} not within {timeout_s} s")
