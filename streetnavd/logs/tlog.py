"""MAVLink telemetry log (``.tlog``) of both directions, signatures stripped, rotated by size.

The format pymavlink (``mavlogdump.py``), MAVProxy, MAVExplorer and QGroundControl read: records of
an 8-byte **big-endian** UNIX time in microseconds followed by one raw MAVLink packet. Received and
sent packets go into the same stream in the order they passed the link (tell them apart by source
system/component: the autopilot is compid 1, streetnavd its configured compid).

MAVLink 2 signatures are removed before a packet is logged (flag cleared, CRC recomputed) so a
log holds no material about the link's key, and SETUP_SIGNING (which carries the key) is never
logged. Timestamps strictly increase even if the wall clock steps back (a companion without GPS
often has no good clock): a step back is logged once and the log goes on 1 us after the last record.

:class:`TlogWriter` is the :attr:`streetnavd.onboard.vehicle_link.VehicleLink.tap` callable. A full disk
or another write error disables the writer (logged once); it never takes the daemon down.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

from streetnavd.log import get_logger

log = get_logger("streetnavd.logs.tlog")

MAVLINK2_MAGIC = 0xFD
MAVLINK1_MAGIC = 0xFE
SIGNED_FLAG = 0x01
SIGNATURE_LEN = 13
MSG_ID_SETUP_SIGNING = 256
DEFAULT_MAX_BYTES = 64 * 1024 * 1024


def strip_signature(packet: bytes) -> bytes | None:
    """The packet without its MAVLink 2 signature (flag cleared, CRC recomputed).

    Unsigned and MAVLink 1 packets come back unchanged; ``None`` for a signed packet whose message
    the dialect does not know (its CRC_EXTRA is needed to recompute the checksum) or a short one.
    """
    if len(packet) < 12 or packet[0] != MAVLINK2_MAGIC or not packet[2] & SIGNED_FLAG:
        return bytes(packet)
    payload_len = packet[1]
    end = 10 + payload_len  # header (10 bytes) + payload; CRC follows
    if len(packet) < end + 2 + SIGNATURE_LEN:
        return None
    from streetnavd.mavlink.connection import dialect_module

    d = dialect_module()
    msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
    cls = d.mavlink_map.get(msg_id)
    if cls is None:
        return None
    out = bytearray(packet[:end])
    out[2] &= ~SIGNED_FLAG & 0xFF
    crc = d.x25crc(bytes(out[1:end]))
    crc.accumulate(bytes([cls.crc_extra]))
    out += struct.pack("<H", crc.crc)
    return bytes(out)


def segment_path(first: Path, index: int) -> Path:
    """``mavlink.tlog``, ``mavlink-001.tlog``, ``mavlink-002.tlog``, ..."""
    first = Path(first)
    return first if index == 0 else first.with_name(f"{first.stem}-{index:03d}{first.suffix}")


class TlogWriter:
    """Writes a rotating ``.tlog``; call it as ``writer(direction, msg)`` (the link's tap)."""

    def __init__(self, path: Path, max_bytes: int = DEFAULT_MAX_BYTES, clock: Callable[[], float] = time.time,
                 flush_s: float = 1.0):
        self.first_path = Path(path)
        self.first_path.parent.mkdir(parents=True, exist_ok=True)
        self.max_bytes = max_bytes
        self.clock = clock
        self.flush_s = flush_s
        self.paths: list[Path] = []
        self.records = 0
        self.records_in = 0
        self.records_out = 0
        self.dropped = 0
        self.failed = False
        self._lock = threading.Lock()
        self._fh = None
        self._size = 0
        self._last_us = 0
        self._last_flush = 0.0
        self._clock_step_logged = False
        self._open_segment()

    def _open_segment(self) -> None:
        path = segment_path(self.first_path, len(self.paths))
        self._fh = path.open("wb")
        self._size = 0
        self.paths.append(path)

    def __call__(self, direction: str, msg) -> None:
        if self.failed:
            return
        try:
            if msg.get_msgId() == MSG_ID_SETUP_SIGNING:
                self.dropped += 1
                return
            buf = msg.get_msgbuf()
        except Exception:  # a message pymavlink could not give back as bytes: skip it, not the link
            self.dropped += 1
            return
        if not buf:
            self.dropped += 1
            return
        if self.write_packet(bytes(buf)):
            if direction == "in":
                self.records_in += 1
            else:
                self.records_out += 1

    def write_packet(self, packet: bytes, t_unix_s: float | None = None) -> bool:
        """Log one raw packet at ``t_unix_s`` (default: now); ``False`` if it was not logged."""
        clean = strip_signature(packet)
        if clean is None:
            self.dropped += 1
            return False
        with self._lock:
            if self.failed or self._fh is None:
                return False
            t_us = int((self.clock() if t_unix_s is None else t_unix_s) * 1e6)
            if t_us <= self._last_us:
                if t_us < self._last_us - 1_000_000 and not self._clock_step_logged:
                    log.warning("tlog_clock_stepped_back", by_s=round((self._last_us - t_us) / 1e6, 3))
                    self._clock_step_logged = True
                t_us = self._last_us + 1
            self._last_us = t_us
            try:
                if self._size and self._size + 8 + len(clean) > self.max_bytes:
                    self._fh.close()
                    self._open_segment()
                    log.info("tlog_rotated", path=str(self.paths[-1]))
                self._fh.write(struct.pack(">Q", t_us) + clean)
                self._size += 8 + len(clean)
                self.records += 1
                now = time.monotonic()
                if now - self._last_flush >= self.flush_s:
                    self._fh.flush()
                    self._last_flush = now
            except OSError as exc:
                self.failed = True
                log.error("tlog_write_failed", path=str(self.paths[-1]), error=str(exc))
                return False
        return True

    def flush(self) -> None:
        with self._lock:
            if self._fh is not None and not self.failed:
                try:
                    self._fh.flush()
                except OSError as exc:
                    self.failed = True
                    log.error("tlog_write_failed", path=str(self.paths[-1]), error=str(exc))

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                try:
                    self._fh.close()
                except OSError as exc:
                    log.error("tlog_write_failed", path=str(self.paths[-1]), error=str(exc))
                self._fh = None


def read_tlog(path: Path, types: set[str] | None = None) -> list[tuple[float, object]]:
    """(UNIX time s, message) of every message in a ``.tlog`` (optionally of ``types``), via pymavlink."""
    from pymavlink import mavutil

    from streetnavd.mavlink.connection import use_mavlink2_dialect

    use_mavlink2_dialect()
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    out = []
    try:
        while True:
            msg = conn.recv_match(type=list(types) if types else None)
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            out.append((float(msg._timestamp), msg))
    finally:
        conn.close()
    return out


__all__ = ["TlogWriter", "read_tlog", "segment_path", "strip_signature"]
