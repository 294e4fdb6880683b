"""``streetnavd fake-autopilot``: the built-in ArduPilot-Copter stand-in as its own process.

Listens (or sends) on one or more pymavlink URLs and runs in real time until SIGINT/SIGTERM
(FORMATS.md section 5). Everything the in-process simulator can configure that a user trying
streetnavd without hardware may want is an option here; faults for tests are ``--fault T:ACTION``.
"""

from __future__ import annotations

import argparse
import math
import signal
import threading

from streetnavd.commands.common import positive_float, seed
from streetnavd.errors import InputError

NAME = "fake-autopilot"
HELP = "run the built-in fake autopilot (MAVLink, kinematic dynamics) until SIGINT/SIGTERM"
DESCRIPTION = (
    "An ArduPilot-Copter stand-in speaking real MAVLink 2 (sysid 1, compid 1) with kinematic dynamics, "
    "a noisy AHRS and barometer, an EKF fed by VISION_POSITION_ESTIMATE/ODOMETRY (GPS off, the default) "
    "or by GPS, missions and parameters. Truth goes out as SIM_STATE and SIMSTATE."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="URL",
        help="pymavlink URL: udpin:HOST:PORT (listen, answer senders), tcpin:HOST:PORT, udpout:HOST:PORT; "
        "repeat for several links (default udpin:127.0.0.1:14550)",
    )
    parser.add_argument("--gps", choices=["on", "off"], default="off",
                        help="off (default): position only from external navigation messages")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing key file: 32 raw bytes, 64 hex digits or a passphrase "
                        "(hashed with sha256 like MAVProxy)")
    parser.add_argument("--require-signing", action="store_true",
                        help="reject unsigned or badly signed messages (needs --signing-key)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of every random error and gust (default 0)")
    parser.add_argument("--origin", metavar="LAT,LON,ALT", default="56.4690,84.9480,120.0",
                        help="geodetic point (deg, deg, m AMSL) of the truth NED origin where the vehicle boots")
    parser.add_argument("--start", metavar="N,E,YAW_DEG", default="0,0,0",
                        help="boot position in the truth NED frame (m, m) and heading (deg)")
    parser.add_argument("--wind", metavar="SPEED,FROM_DEG[,GUST]", default="2,270,0.7",
                        help="mean wind (m/s), direction it blows from (deg), gust std (m/s); '0,0,0' for calm")
    parser.add_argument("--vibration-deg", type=float, default=7.0,
                        help="peak roll/pitch wobble in flight (deg, default 7 as in the paper)")
    parser.add_argument("--perfect-sensors", action="store_true",
                        help="no compass, baro or IMU errors and an EKF that knows each estimate's age "
                             "(for debugging; the default is honest)")
    parser.add_argument("--rate", action="append", default=[], metavar="MSG=HZ",
                        help="telemetry rate, e.g. ATTITUDE=50 (0 turns it off); repeatable")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="ArduPilot parameter at boot, e.g. GUID_TIMEOUT=3; repeatable")
    parser.add_argument("--fault", action="append", default=[], metavar="T:ACTION",
                        help="scheduled fault at T s: reboot, mode=NAME, gps=on|off, drop=S, delay=MS, loss=F")
    parser.add_argument("--duration-s", type=positive_float, default=None,
                        help="stop after this many seconds (default: run until SIGINT/SIGTERM)")


def _floats(text: str, option: str, n_min: int, n_max: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{option} {text!r}: expected comma-separated numbers") from None
    if not n_min <= len(values) <= n_max or not all(math.isfinite(v) for v in values):
        raise InputError(f"{option} {text!r}: expected {n_min}..{n_max} finite numbers")
    return values


def _pairs(items: list[str], option: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise InputError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise InputError(f"{option} {item!r}: value is not a number") from None
        if not math.isfinite(out[name.strip().upper()]):
            raise InputError(f"{option} {item!r}: value is not finite")
    return out


def build_config(args: argparse.Namespace):
    """Command-line options -> :class:`FakeAutopilotConfig` (InputError names the bad option)."""
    from streetnavd.sim.autopilot_params import PARAM_SPECS
    from streetnavd.sim.fake_autopilot import FakeAutopilotConfig
    from streetnavd.sim.fake_faults import parse_fault
    from streetnavd.sim.fake_telemetry import DEFAULT_RATES_HZ
    from streetnavd.sim.sensors import AhrsErrorConfig, BaroErrorConfig, GpsErrorConfig
    from streetnavd.sim.vehicle import VehicleConfig
    from streetnavd.sim.vehicle_wind import WindConfig

    lat, lon, alt = _floats(args.origin, "--origin", 3, 3)
    north, east, yaw_deg = _floats(args.start, "--start", 3, 3)
    wind = _floats(args.wind, "--wind", 2, 3)
    if wind[0] < 0 or (len(wind) > 2 and wind[2] < 0):
        raise InputError(f"--wind {args.wind!r}: speed and gust must be >= 0")
    if not 0.0 <= args.vibration_deg < 30.0:
        raise InputError("--vibration-deg must be in [0, 30)")
    rates = _pairs(args.rate, "--rate")
    if any(hz < 0 for hz in rates.values()):
        raise InputError("--rate: a rate is >= 0 Hz (0 turns the message off)")
    unknown = sorted(set(rates) - set(DEFAULT_RATES_HZ))
    if unknown:
        raise InputError(f"--rate: unknown message(s) {', '.join(unknown)} (one of {', '.join(DEFAULT_RATES_HZ)})")
    params = _pairs(args.param, "--param")
    known = {s.name for s in PARAM_SPECS}
    unknown = sorted(set(params) - known)
    if unknown:
        raise InputError(f"--param: unknown parameter(s) {', '.join(unknown)}")
    faults = tuple(parse_fault(spec) for spec in args.fault)
    extra = {}
    if args.perfect_sensors:
        from streetnavd.sim.autopilot_ekf import EkfConfig

        extra = {"ahrs": AhrsErrorConfig.perfect(), "baro": BaroErrorConfig.perfect(),
                 "gps_errors": GpsErrorConfig(0.0, 0.0, 30.0, 0.0),
                 "ekf": EkfConfig.perfect()}
    try:
        return FakeAutopilotConfig(
            seed=args.seed,
            gps=args.gps == "on",
            origin_lat_deg=lat,
            origin_lon_deg=lon,
            origin_alt_m=alt,
            start_north_m=north,
            start_east_m=east,
            start_yaw_rad=math.radians(yaw_deg),
            vehicle=VehicleConfig(vibration_peak_rad=math.radians(args.vibration_deg)),
            wind=WindConfig(speed_m_s=wind[0], from_direction_rad=math.radians(wind[1]),
                            gust_std_m_s=wind[2] if len(wind) > 2 else 0.0),
            rates_hz=rates,
            params=params,
            faults=faults,
            **extra,
        )
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def run(args: argparse.Namespace) -> int:
    from streetnavd.log import get_logger
    from streetnavd.mavlink.connection import parse_link_url
    from streetnavd.mavlink.signing import load_signing_key
    from streetnavd.sim.fake_autopilot import FakeAutopilot

    log = get_logger("streetnavd.fake_autopilot")
    urls = [parse_link_url(u) for u in (args.listen or ["udpin:127.0.0.1:14550"])]
    if args.require_signing and not args.signing_key:
        raise InputError("--require-signing needs --signing-key FILE")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    config = build_config(args)

    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        log.info("stopping", signal=signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with FakeAutopilot(config, links=urls, signing_key=key, require_signing=args.require_signing) as ap:
            for url, port in zip(urls, ap.link_ports(), strict=True):
                bound = port if url.listens and port else url.port  # the real port after listening on 0
                log.info("fake autopilot link", url=f"{url.scheme}:{url.host}:{bound}",
                         gps=args.gps, signing=key is not None, require_signing=args.require_signing)
            ap.run_realtime(stop, duration_s=args.duration_s)
            log.info("fake autopilot stopped", t_s=round(ap.t_s, 3), **ap.counters())
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
