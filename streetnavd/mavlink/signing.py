"""MAVLink 2 signing: keys, timestamps and setting a pymavlink link up (MAVLINK.md "Signing").

A key is 32 bytes. MAVProxy and Mission Planner derive it as ``sha256(passphrase)``; we accept
the same so one passphrase configures all of them. The signing timestamp counts 10 us units
since 2015-01-01 UTC; a receiver rejects a new stream more than a minute behind its own
timestamp, so a long-running link must keep its timestamp near the wall clock (MAVProxy bumps
it every 10 s; :func:`keep_timestamp_current` does the same).

Signing protects against injected and replayed commands; it does not encrypt. Keys and
SETUP_SIGNING never go into logs.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import time
from collections.abc import Callable
from pathlib import Path

from streetnavd.errors import InputError

KEY_LEN_BYTES = 32
#: UNIX time of the MAVLink signing epoch, 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1420070400
#: Timestamp units per second (10 us).
TICKS_PER_S = 100_000
#: How often MAVProxy moves its timestamp up to the wall clock.
TIMESTAMP_BUMP_PERIOD_S = 10.0
#: RADIO_STATUS comes from the radio, which cannot sign; ArduPilot accepts it unsigned.
ALWAYS_ACCEPTED_UNSIGNED_MSG_IDS = frozenset({109})

_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


def key_from_passphrase(passphrase: str) -> bytes:
    """MAVProxy's ``signing setup PASSPHRASE``: the key is sha256 of the passphrase."""
    if not passphrase:
        raise InputError("signing passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


#: Permission bits a key file must not have: readable or writable by its group or by others.
FORBIDDEN_KEY_MODE_BITS = 0o066


def check_key_file_private(path: str | Path) -> None:
    """Refuse a key file that anyone but its owner (the service user) can read or change.

    Whoever can read the key can sign commands the autopilot will obey. By hand: ``chmod 600
    FILE``. systemd's ``LoadCredential=`` (docs/deployment.md) hands the service a copy that only
    its user can read, often through a POSIX ACL (root-owned 0400 plus ``user:SERVICE:r``, which
    shows as mode 0440): an ACL is judged by its entries, and a file in the service's own
    ``$CREDENTIALS_DIRECTORY`` is trusted as systemd made it.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except OSError as exc:
        raise InputError(f"signing key {p}: cannot read: {exc.strerror or exc}") from exc
    creds = os.environ.get("CREDENTIALS_DIRECTORY")
    if creds and p.resolve().parent == Path(creds).resolve():
        return
    acl = _posix_acl(p)
    if acl is not None:
        who = _acl_readers_besides_us(acl)
        if who:
            raise InputError(f"signing key {p}: its ACL lets {', '.join(who)} read or change it; it must be "
                             f"readable by the service user only (setfacl -b {p}; chmod 600 {p})")
        return
    bad = mode & FORBIDDEN_KEY_MODE_BITS
    if bad:
        who_ = " and ".join(w for w, bits in (("its group", 0o060), ("others", 0o006)) if bad & bits)
        raise InputError(f"signing key {p}: mode {mode & 0o777:04o} lets {who_} read or change it; "
                         f"it must be readable by the service user only (chmod 600 {p})")


# POSIX ACL xattr (linux/posix_acl_xattr.h): version 2, then (tag u16, perm u16, id u32) entries.
_ACL_USER, _ACL_GROUP_OBJ, _ACL_GROUP, _ACL_MASK, _ACL_OTHER = 0x02, 0x04, 0x08, 0x10, 0x20
_ACL_READ, _ACL_WRITE = 4, 2


def _posix_acl(path: Path) -> list[tuple[int, int, int]] | None:
    try:
        raw = os.getxattr(path, "system.posix_acl_access")
    except (OSError, AttributeError):
        return None  # no ACL (or no ACL support): the mode bits say it all
    if len(raw) < 4 or struct.unpack_from("<I", raw)[0] != 2:
        return None
    return [struct.unpack_from("<HHI", raw, off) for off in range(4, len(raw) - 7, 8)]


def _acl_readers_besides_us(entries: list[tuple[int, int, int]]) -> list[str]:
    mask = next((perm for tag, perm, _ in entries if tag == _ACL_MASK), 7)
    me = os.geteuid()
    who = []
    for tag, perm, ident in entries:
        rw = perm & (_ACL_READ | _ACL_WRITE)
        if tag in (_ACL_USER, _ACL_GROUP_OBJ, _ACL_GROUP):
            rw &= mask
        if not rw:
            continue
        if tag == _ACL_USER and ident != me:
            who.append(f"user {ident}")
        elif tag in (_ACL_GROUP_OBJ, _ACL_GROUP):
            who.append("its group" if tag == _ACL_GROUP_OBJ else f"group {ident}")
        elif tag == _ACL_OTHER:
            who.append("others")
    return who


def load_signing_key(path: str | Path, require_private: bool = True) -> bytes:
    """Read a key file: 32 raw bytes, 64 hex digits, or a one-line passphrase (hashed as MAVProxy does).

    Raw means exactly 32 bytes that are not all printable text; a 32-character passphrase is
    therefore still treated as a passphrase. With ``require_private`` (the default) a file that
    its group or others may read or write is refused (:func:`check_key_file_private`).
    """
    p = Path(path)
    if require_private:
        check_key_file_private(p)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"signing key {p}: cannot read: {exc.strerror or exc}") from exc
    if len(data) == KEY_LEN_BYTES and not _is_printable_text(data):
        return data
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise InputError(
            f"signing key {p}: not 32 raw bytes, 64 hex digits or a text passphrase ({len(data)} bytes)"
        ) from None
    if not text:
        raise InputError(f"signing key {p}: file is empty")
    if "\n" in text:
        raise InputError(f"signing key {p}: expected one line (a passphrase or 64 hex digits)")
    if _HEX_KEY.fullmatch(text):
        return bytes.fromhex(text)
    return key_from_passphrase(text)


def _is_printable_text(data: bytes) -> bool:
    return all(32 <= b < 127 or b in (9, 10, 13) for b in data)


def signing_timestamp(unix_s: float | None = None) -> int:
    """Signing timestamp (10 us ticks since 2015-01-01) for a UNIX time (default: now)."""
    t = time.time() if unix_s is None else unix_s
    return int(max(0.0, t - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def unsigned_policy(require_signing: bool) -> Callable[[object, int], bool]:
    """pymavlink ``allow_unsigned_callback``: which unsigned (or badly signed) messages to accept.

    When signing is required only RADIO_STATUS passes, as on ArduPilot; otherwise everything
    passes and signing only authenticates what we send.
    """
    if require_signing:
        return lambda _mav, msg_id: msg_id in ALWAYS_ACCEPTED_UNSIGNED_MSG_IDS
    return lambda _mav, _msg_id: True


def setup_link_signing(conn, key: bytes, require_signing: bool, link_id: int = 0, unix_s: float | None = None) -> None:
    """Sign everything ``conn`` sends with ``key``; reject unsigned input when ``require_signing``.

    Rejected frames come out of ``conn.recv_msg()`` as BAD_DATA "Invalid signature" and are
    counted in ``conn.mav.signing.reject_count`` / ``badsig_count``.
    """
    if len(key) != KEY_LEN_BYTES:
        raise ValueError(f"signing key must be {KEY_LEN_BYTES} bytes, got {len(key)}")
    conn.setup_signing(
        key,
        sign_outgoing=True,
        allow_unsigned_callback=unsigned_policy(require_signing),
        initial_timestamp=signing_timestamp(unix_s),
        link_id=link_id,
    )
    harden_signature_check(conn.mav)


def harden_signature_check(mav) -> None:
    """Check a frame's signature *before* its timestamp is recorded (pymavlink 2.4.50 does it after).

    pymavlink's ``check_signature`` stores the timestamp of a new or newer frame for its stream
    (link_id, sysid, compid) and only then compares the hash. One forged frame with a bad
    signature and a timestamp far in the future therefore makes every later genuine frame of
    that stream "old" and rejected: a forger who cannot sign can still silence the autopilot.
    The MAVLink C library compares the hash first; so does this replacement, which keeps
    pymavlink's rules otherwise (a new stream at most a minute behind, strictly increasing
    timestamps per stream, our own timestamp moved up to the newest one accepted).
    """
    signing = mav.signing
    unpack = mav.mav_sign_unpacker.unpack

    def check_signature(msgbuf, src_system: int, src_component: int) -> bool:
        h = hashlib.sha256()
        h.update(signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # a replay, or out of order
        if last is None and timestamp + 60 * TICKS_PER_S < signing.timestamp:
            return False  # a new stream more than a minute behind us
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    mav.check_signature = check_signature


def keep_timestamp_current(conn, unix_s: float | None = None) -> None:
    """Move the link's signing timestamp up to the wall clock if it fell behind (never back).

    pymavlink advances the timestamp by one tick per signed message only, so an idle or slow
    link drifts behind real time and a restarted peer would reject it as a stale stream.
    """
    signing = conn.mav.signing
    if signing.secret_key is None:
        return
    now_ticks = signing_timestamp(unix_s)
    signing.timestamp = max(signing.timestamp, now_ticks)


def is_signature_rejection(msg) -> bool:
    """True for the BAD_DATA pymavlink produces when it drops a frame for its signature."""
    return msg.get_type() == "BAD_DATA" and "signature" in str(getattr(msg, "reason", "")).lower()
