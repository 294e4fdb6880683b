"""Malformed MAVLink for robustness tests: valid frames, mutated frames, random bytes (seeded).

:class:`FrameFuzzer` makes datagrams of three kinds:

- *valid*: a message the daemon handles (HEARTBEAT, ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME,
  COMMAND_ACK, STATUSTEXT, GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED, ALTITUDE, SIM_STATE, ...) with
  random field values (NaN, inf and extremes included), random or the autopilot's sysid/compid,
  sometimes signed with a key the receiver does not have;
- *mutated*: a valid frame with bits flipped, bytes replaced, inserted or deleted, truncated,
  the length byte or the incompat flags changed, two frames spliced -- and, for a third of them,
  the CRC recomputed so the mutation reaches the message decoder instead of stopping at the CRC;
- *random*: random bytes, sometimes starting with a MAVLink 1 or 2 magic byte.

:func:`fuzz_parser` feeds datagrams straight to a pymavlink parser plus the daemon's message
handling; :func:`fuzz_link_over_udp` sends them over a real UDP socket to a
:class:`~streetnavd.onboard.vehicle_link.VehicleLink` and checks that a valid heartbeat is still heard
after the storm. ``tools/fuzz_mavlink.py`` runs both at scale.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from streetnavd.mavlink.connection import dialect_module

#: Messages generated with random field values (the daemon handles most of them).
MESSAGES = ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "COMMAND_ACK", "STATUSTEXT",
            "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED", "ALTITUDE", "SIM_STATE", "SIMSTATE", "PARAM_VALUE",
            "SYS_STATUS", "MISSION_ITEM_INT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "TIMESYNC")
MUTATIONS = ("bitflip", "replace", "insert", "delete", "truncate", "length", "flags", "splice", "duplicate")

_SPECIAL_FLOATS = (float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e38, -1e38, 1e-45)
_INT_RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535), "i": (-2**31, 2**31 - 1),
               "I": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1)}


@dataclass
class FuzzStats:
    datagrams: int = 0
    by_kind: Counter = field(default_factory=Counter)
    parsed: Counter = field(default_factory=Counter)  # message types out of the parser (BAD_DATA included)
    exceptions: Counter = field(default_factory=Counter)  # anything that escaped: each one a bug
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        return {"datagrams": self.datagrams, "by_kind": dict(self.by_kind), "bad_data": self.parsed["BAD_DATA"],
                "messages": sum(v for k, v in self.parsed.items() if k != "BAD_DATA"),
                "exceptions": dict(self.exceptions), "wall_s": round(self.wall_s, 2)}


class FrameFuzzer:
    """Seeded generator of valid, mutated and random MAVLink 2 datagrams (see the module docstring)."""

    def __init__(self, seed: int = 0, mutated_fraction: float = 0.6, random_fraction: float = 0.2,
                 forge: bool = True):
        #: With ``forge`` most valid frames carry the autopilot's ids (1, 1) and a third of the
        #: mutations get a fixed CRC: forgeries, which only signing keeps out. Without it the
        #: frames come from other systems and mutations keep their broken CRC: line noise.
        self.forge = forge
        self.rng = np.random.default_rng(seed)
        self.d = dialect_module()
        self.mutated_fraction = mutated_fraction
        self.random_fraction = random_fraction
        self._classes = [getattr(self.d, f"MAVLink_{name.lower()}_message") for name in MESSAGES]
        self._mav_plain = self.d.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav_signed = self.d.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav_signed.signing.secret_key = bytes(self.rng.integers(0, 256, 32, dtype=np.uint8))
        self._mav_signed.signing.sign_outgoing = True
        self._mav_signed.signing.timestamp = 1

    # ---- valid frames -------------------------------------------------------------------------------

    def _value(self, fmt: str, array_len: int):
        r = self.rng
        if fmt == "s":
            n = array_len or 1
            return bytes(r.integers(0, 256, n, dtype=np.uint8)) if r.random() < 0.5 else b"fuzz"[:n]
        if array_len:
            return [self._value(fmt, 0) for _ in range(array_len)]
        if fmt in ("f", "d"):
            if r.random() < 0.25:
                return _SPECIAL_FLOATS[int(r.integers(len(_SPECIAL_FLOATS)))]
            return float(r.normal(0.0, 10.0 ** float(r.integers(-2, 6))))
        lo, hi = _INT_RANGES[fmt]
        pick = r.random()
        if pick < 0.15:
            return lo
        if pick < 0.3:
            return hi
        return int(r.integers(lo, hi, endpoint=True, dtype=np.int64)) if hi < 2**63 else int(r.integers(0, 2**62))

    def valid_frame(self) -> bytes:
        r = self.rng
        cls = self._classes[int(r.integers(len(self._classes)))]
        fmts = _field_formats(cls)
        values = [self._value(f, n) for f, n in fmts]
        try:
            msg = cls(*values)
        except (TypeError, ValueError, struct.error):
            msg = self.d.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3)
        mav = self._mav_signed if r.random() < 0.2 else self._mav_plain
        if self.forge and r.random() < 0.7:
            mav.srcSystem, mav.srcComponent = 1, 1  # as if from the autopilot: reaches the handlers
        else:
            mav.srcSystem, mav.srcComponent = int(r.integers(2, 256)), int(r.integers(0, 256))
        try:
            buf = bytes(msg.pack(mav))
        except (struct.error, ValueError, TypeError, OverflowError):
            buf = bytes(self.d.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3).pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return buf

    # ---- mutations ----------------------------------------------------------------------------------

    def mutate(self, buf: bytes) -> bytes:
        r = self.rng
        b = bytearray(buf)
        for _ in range(int(r.integers(1, 4))):
            kind = MUTATIONS[int(r.integers(len(MUTATIONS)))]
            if not b:
                b = bytearray(b"\xfd")
            i = int(r.integers(len(b)))
            if kind == "bitflip":
                b[i] ^= 1 << int(r.integers(8))
            elif kind == "replace":
                b[i] = int(r.integers(256))
            elif kind == "insert":
                b[i:i] = bytes(r.integers(0, 256, int(r.integers(1, 16)), dtype=np.uint8))
            elif kind == "delete":
                del b[i:i + int(r.integers(1, 16))]
            elif kind == "truncate":
                del b[i:]
            elif kind == "length" and len(b) > 1:
                b[1] = int(r.integers(256))
            elif kind == "flags" and len(b) > 2:
                b[2] = int(r.integers(256))
            elif kind == "splice":
                other = self.valid_frame()
                b = b[:i] + bytearray(other[int(r.integers(len(other))):])
            elif kind == "duplicate":
                b = b + b
        if self.forge and r.random() < 0.35:
            _fix_crc(b, self.d)
        return bytes(b)

    def random_bytes(self) -> bytes:
        r = self.rng
        n = int(r.integers(0, 300))
        data = bytearray(r.integers(0, 256, n, dtype=np.uint8))
        if data and r.random() < 0.6:
            data[0] = 0xFD if r.random() < 0.7 else 0xFE
        return bytes(data)

    def datagram(self) -> tuple[str, bytes]:
        x = self.rng.random()
        if x < self.random_fraction:
            return "random", self.random_bytes()
        if x < self.random_fraction + self.mutated_fraction:
            return "mutated", self.mutate(self.valid_frame())
        return "valid", self.valid_frame()


_TYPE_FORMATS = {"float": "f", "double": "d", "char": "s", "uint8_t": "B", "int8_t": "b", "uint16_t": "H",
                 "int16_t": "h", "uint32_t": "I", "int32_t": "i", "uint64_t": "Q", "int64_t": "q",
                 "uint8_t_mavlink_version": "B"}


def _field_formats(cls) -> list[tuple[str, int]]:
    """(struct format char, array length or 0) of each constructor argument, in constructor order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(_TYPE_FORMATS.get(t, "B"), lengths.get(name, 0)) for name, t in zip(cls.fieldnames, cls.fieldtypes,
                                                                                 strict=True)]


def _fix_crc(b: bytearray, d) -> None:
    """Recompute a MAVLink 2 frame's CRC in place (so a mutation gets past the CRC check)."""
    if len(b) < 12 or b[0] != 0xFD:
        return
    n = b[1]
    end = 10 + n
    if len(b) < end + 2:
        return
    msgid = b[7] | (b[8] << 8) | (b[9] << 16)
    cls = d.mavlink_map.get(msgid)
    if cls is None:
        return
    crc = d.x25crc(bytes(b[1:end]))
    crc.accumulate(struct.pack("B", cls.crc_extra))
    b[end:end + 2] = struct.pack("<H", crc.crc)


# ---- runners ------------------------------------------------------------------------------------------


def fuzz_parser(n: int, seed: int = 0, handle=None) -> FuzzStats:
    """Feed ``n`` datagrams to a fresh pymavlink parser, one at a time, each through ``handle(msg)``
    (the daemon's per-message handling) too. Exceptions are counted, not raised."""
    fz = FrameFuzzer(seed)
    d = fz.d
    mav = d.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.robust_parsing = True
    stats = FuzzStats()
    t0 = time.perf_counter()
    for _ in range(n):
        kind, data = fz.datagram()
        stats.datagrams += 1
        stats.by_kind[kind] += 1
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, d.HEADER_LEN_V1 + 2
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as exc:
            stats.exceptions[f"parse:{type(exc).__name__}"] += 1
            continue
        for m in msgs:
            stats.parsed[m.get_type()] += 1
            if handle is not None:
                try:
                    handle(m)
                except Exception as exc:
                    stats.exceptions[f"handle:{m.get_type()}:{type(exc).__name__}"] += 1
    stats.wall_s = time.perf_counter() - t0
    return stats


@dataclass
class LinkFuzzResult:
    stats: FuzzStats
    link_bad_data: int
    link_bad_values: int
    link_handler_errors: int
    link_signature_rejections: int
    heartbeat_after_storm: bool
    mode_after_storm: str
    datagrams_read: int

    def as_dict(self) -> dict:
        return {**self.stats.as_dict(), "link_bad_data": self.link_bad_data, "link_bad_values": self.link_bad_values,
                "link_handler_errors": self.link_handler_errors,
                "link_signature_rejections": self.link_signature_rejections,
                "messages_read_by_link": self.datagrams_read, "heartbeat_after_storm": self.heartbeat_after_storm,
                "mode_after_storm": self.mode_after_storm}


def fuzz_link_over_udp(n: int, seed: int = 0, batch: int = 100, signing_key: bytes | None = None) -> LinkFuzzResult:
    """Send ``n`` fuzz datagrams over loopback UDP to a :class:`VehicleLink` (``udpin``), polling it
    between batches; then one valid HEARTBEAT (GUIDED, armed) from the autopilot's ids, which
    must be heard. With ``signing_key`` the link requires signatures and the heartbeat is signed."""
    from streetnavd.mavlink.connection import local_port
    from streetnavd.onboard.vehicle_link import VehicleLink

    link = VehicleLink("udpin:127.0.0.1:0", signing_key=signing_key, require_signing=signing_key is not None)
    port = local_port(link.conn)
    assert port is not None
    fz = FrameFuzzer(seed)
    stats = FuzzStats()
    read = 0
    now = 0.0
    t0 = time.perf_counter()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        try:
            for i in range(n):
                kind, data = fz.datagram()
                stats.datagrams += 1
                stats.by_kind[kind] += 1
                if data:  # a zero-length datagram is nothing on the wire
                    tx.sendto(data, ("127.0.0.1", port))
                if (i + 1) % batch == 0:
                    now += 0.01
                    msgs = link.poll(now)
                    read += len(msgs)
                    for m in msgs:
                        stats.parsed[m.get_type()] += 1
            now += 0.01
            for m in link.poll(now):
                stats.parsed[m.get_type()] += 1
            last_hb = link.state.last_heartbeat_s
            # After the storm: one good heartbeat from the autopilot, GUIDED and armed.
            mav = fz.d.MAVLink(None, srcSystem=1, srcComponent=1)
            if signing_key is not None:
                mav.signing.secret_key = signing_key
                mav.signing.sign_outgoing = True
                from streetnavd.mavlink.signing import signing_timestamp

                mav.signing.timestamp = signing_timestamp() + 100 * 100_000
            hb = fz.d.MAVLink_heartbeat_message(2, 3, 1 | 128, 4, 4, 3)
            tx.sendto(bytes(hb.pack(mav)), ("127.0.0.1", port))
            heard = False
            for _ in range(100):
                now += 0.01
                link.poll(now)
                if link.state.last_heartbeat_s is not None and link.state.last_heartbeat_s != last_hb \
                        and link.state.last_heartbeat_s == now:
                    heard = link.state.guided and link.state.armed
                    break
                time.sleep(0.002)
        finally:
            link.close()
    stats.wall_s = time.perf_counter() - t0
    st = link.state
    return LinkFuzzResult(stats, st.bad_data, st.bad_values, st.handler_errors, st.signature_rejections, heard,
                          st.mode_name, read)


def daemon_handler():
    """The daemon's per-message handling (:meth:`VehicleLink._handle`, as :meth:`~VehicleLink.poll`
    calls it) on a link whose socket is never read; returns ``(handle, link)``. ``handle`` also
    checks that no non-finite attitude got into the link's state. Close the link when done."""
    from streetnavd.onboard.vehicle_link import VehicleLink

    link = VehicleLink("udpin:127.0.0.1:0")
    clock = {"t": 0.0}

    def handle(msg) -> None:
        clock["t"] += 0.001
        link._handle(msg, clock["t"])
        att = link.attitude_at(clock["t"])
        if att is not None and not all(math.isfinite(v) for v in (att.roll_rad, att.pitch_rad, att.yaw_rad)):
            raise ValueError("a non-finite attitude got through")

    return handle, link


__all__ = ["FrameFuzzer", "FuzzStats", "LinkFuzzResult", "daemon_handler", "fuzz_link_over_udp", "fuzz_parser"]
