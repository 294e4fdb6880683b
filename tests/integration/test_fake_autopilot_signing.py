"""MAVLink 2 signing on the fake autopilot: keys, signed sessions, rejected unsigned commands."""

from __future__ import annotations

import hashlib

import pytest

from streetnavd.errors import InputError
from streetnavd.mavlink.constants import MavResult
from streetnavd.mavlink.signing import (
    SIGNING_EPOCH_UNIX_S,
    keep_timestamp_current,
    key_from_passphrase,
    load_signing_key,
    signing_timestamp,
)

KEY = key_from_passphrase("streetnavd test passphrase")
OTHER_KEY = key_from_passphrase("not the same")


def test_key_from_passphrase_is_sha256_like_mavproxy():
    assert key_from_passphrase("abc") == hashlib.sha256(b"abc").digest()
    assert len(KEY) == 32


def _private(path, content: bytes):
    path.write_bytes(content)
    path.chmod(0o600)
    return path


def test_load_signing_key_forms(tmp_path):
    raw = bytes(range(32))
    assert load_signing_key(_private(tmp_path / "raw.key", raw)) == raw
    assert load_signing_key(_private(tmp_path / "hex.key", raw.hex().encode() + b"\n")) == raw
    assert load_signing_key(_private(tmp_path / "pass.key", b"correct horse battery staple\n")) == \
        hashlib.sha256(b"correct horse battery staple").digest()
    # A printable 32-character file is a passphrase, not a raw key.
    assert load_signing_key(_private(tmp_path / "p32.key", b"a" * 32)) == hashlib.sha256(b"a" * 32).digest()


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o620, 0o602])
def test_load_signing_key_refuses_a_file_others_can_read_or_change(tmp_path, mode):
    path = _private(tmp_path / "k.key", b"a passphrase\n")
    path.chmod(mode)
    with pytest.raises(InputError, match=r"readable by the service user only \(chmod 600"):
        load_signing_key(path)
    path.chmod(0o400)
    assert load_signing_key(path) == key_from_passphrase("a passphrase")


@pytest.mark.parametrize(("content", "message"), [(b"", "empty"), (b"one\ntwo\n", "one line"),
                                                   (b"\xff\xfe\x00", "not 32 raw bytes")])
def test_load_signing_key_rejects_bad_files(tmp_path, content, message):
    path = _private(tmp_path / "bad.key", content)
    with pytest.raises(InputError, match=message):
        load_signing_key(path)
    with pytest.raises(InputError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


def test_signing_timestamp_units():
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.0) == 100_000
    assert signing_timestamp(0.0) == 0


def test_signed_session_works(lockstep_factory):
    ls = lockstep_factory(signing_key=KEY, require_signing=True, client_key=KEY)
    ack = ls.command(176, 1, 2)  # ALT_HOLD
    assert ack.result == MavResult.ACCEPTED
    msgs = ls.run(2.0)
    assert msgs and all(m.get_signed() for m in msgs)
    # The client checked every signature against the key and found them good.
    assert ls.client.mav.signing.goodsig_count > 20
    assert ls.client.mav.signing.badsig_count == 0
    assert ls.ap.counters()["link_signature_rejected"] == 0


def test_unsigned_command_rejected_when_signing_required(lockstep_factory):
    ls = lockstep_factory(signing_key=KEY, require_signing=True)
    before = ls.ap.counters()["link_signature_rejected"]
    ls.send("command_long", 1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0)
    msgs = ls.collect(1.0)
    assert "COMMAND_ACK" not in [m.get_type() for m in msgs]
    assert ls.ap.counters()["link_signature_rejected"] == before + 1
    assert ls.ap.counters()["commands_received"] == 0
    assert ls.ap.mode == 0  # still STABILIZE


def test_wrongly_signed_command_rejected(lockstep_factory):
    ls = lockstep_factory(signing_key=KEY, require_signing=True, client_key=OTHER_KEY)
    ls.send("command_long", 1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0)
    assert "COMMAND_ACK" not in [m.get_type() for m in ls.collect(1.0)]
    assert ls.ap.counters()["link_signature_rejected"] >= 1
    assert ls.ap.mode == 0


def test_key_without_require_accepts_unsigned_and_signs_replies(lockstep_factory):
    ls = lockstep_factory(signing_key=KEY, require_signing=False)
    ack = ls.command(176, 1, 2)
    assert ack.result == MavResult.ACCEPTED
    # The client has no key, so pymavlink cannot verify; the frame still carries the signed flag.
    assert ack.get_msgbuf()[2] & 0x01
    buf = ack.get_msgbuf()
    assert len(buf) == 10 + buf[1] + 2 + 13  # header, payload, CRC, 13-byte signature


def test_signing_timestamp_is_near_wall_clock_and_kept_current(lockstep_factory):
    ls = lockstep_factory(signing_key=KEY, require_signing=True, client_key=KEY)
    conn = ls.ap.links[0].conn
    now_ticks = signing_timestamp()
    assert abs(conn.mav.signing.timestamp - now_ticks) < 60 * 100_000
    conn.mav.signing.timestamp -= 120 * 100_000  # two minutes behind, as an idle link gets
    keep_timestamp_current(conn)
    assert conn.mav.signing.timestamp >= now_ticks
    before = conn.mav.signing.timestamp
    keep_timestamp_current(conn, unix_s=0.0)  # never backwards
    assert conn.mav.signing.timestamp == before


def test_require_signing_needs_a_key():
    from streetnavd.sim.fake_autopilot import FakeAutopilot

    with pytest.raises(ValueError, match="signing key"):
        FakeAutopilot(require_signing=True)
