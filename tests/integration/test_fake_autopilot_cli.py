"""``streetnavd fake-autopilot`` as a process (FORMATS.md section 5), and its URL handling."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from streetnavd.cli import main
from streetnavd.errors import InputError
from streetnavd.mavlink.connection import LinkUrl, open_link, parse_link_url
from streetnavd.mavlink.signing import key_from_passphrase, setup_link_signing

from .conftest import fake_process, free_tcp_port, free_udp_port


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", LinkUrl("udpin", "127.0.0.1", 14550)),
        ("udpout:localhost:14551", LinkUrl("udpout", "localhost", 14551)),
        ("tcpin:0.0.0.0:5760", LinkUrl("tcpin", "0.0.0.0", 5760)),
        ("tcp:127.0.0.1:5762", LinkUrl("tcp", "127.0.0.1", 5762)),
        ("udpin:127.0.0.1:0", LinkUrl("udpin", "127.0.0.1", 0)),
    ],
)
def test_parse_link_url(url, expected):
    assert parse_link_url(url) == expected
    assert str(expected) == url


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("udp://:14540", "not SCHEME://"),
        ("serial:/dev/ttyUSB0:57600", "unknown scheme"),
        ("udpin:127.0.0.1", "SCHEME:HOST:PORT"),
        ("udpin:127.0.0.1:port", "not a number"),
        ("udpout:127.0.0.1:0", "out of range"),
        ("udpin:127.0.0.1:70000", "out of range"),
        ("udpin::14550", "missing host"),
    ],
)
def test_parse_link_url_rejects(url, message):
    with pytest.raises(InputError, match=message):
        parse_link_url(url)


@pytest.mark.parametrize(
    "argv",
    [
        ["fake-autopilot", "--listen", "udp://:14550"],
        ["fake-autopilot", "--require-signing"],
        ["fake-autopilot", "--fault", "soon:reboot"],
        ["fake-autopilot", "--rate", "NOT_A_MESSAGE=5"],
        ["fake-autopilot", "--param", "NO_SUCH_PARAM=1"],
        ["fake-autopilot", "--wind", "3"],
        ["fake-autopilot", "--signing-key", "/nonexistent/key"],
    ],
)
def test_bad_usage_exits_2_with_a_message(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("streetnavd fake-autopilot: ")


def test_process_answers_and_stops_on_sigterm(tmp_path):
    with fake_process(tmp_path) as fp:
        assert fp.proc.poll() is None
        t0 = time.monotonic()
        fp.proc.send_signal(signal.SIGTERM)
        assert fp.proc.wait(10) == 0
        assert time.monotonic() - t0 < 3.0
    log = fp.log()
    assert "fake autopilot link" in log and "fake autopilot stopped" in log


@pytest.mark.slow
def test_process_stops_on_sigint(tmp_path):
    with fake_process(tmp_path) as fp:
        fp.proc.send_signal(signal.SIGINT)
        assert fp.proc.wait(10) == 0


def test_duration_option_ends_the_run(tmp_path):
    port = free_udp_port()
    proc = subprocess.run([sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen",
                           f"udpin:127.0.0.1:{port}", "--duration-s", "0.5"], capture_output=True, timeout=30,
                          check=False)
    assert proc.returncode == 0


@pytest.mark.slow
def test_tcpin_link(tmp_path):
    port = free_tcp_port()
    args = [sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen", f"tcpin:127.0.0.1:{port}"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        conn = None
        end = time.monotonic() + 15
        while conn is None:
            try:
                conn = open_link(f"tcp:127.0.0.1:{port}", 255, 190)
            except InputError:
                assert time.monotonic() < end, "tcpin never listened"
                time.sleep(0.2)
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert msg is not None and msg.autopilot == 3
        conn.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0


def test_udpout_link_sends_to_a_listener():
    port = free_udp_port()
    listener = open_link(f"udpin:127.0.0.1:{port}", 255, 190)
    proc = subprocess.Popen([sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen",
                             f"udpout:127.0.0.1:{port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        msg = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=15)
        assert msg is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        listener.close()


@pytest.mark.slow
def test_signing_options_as_a_process(tmp_path):
    key_file = tmp_path / "key.txt"
    key_file.write_text("process passphrase\n")
    key_file.chmod(0o600)
    key = key_from_passphrase("process passphrase")
    with fake_process(tmp_path, extra_args=("--signing-key", str(key_file), "--require-signing"),
                      wait=False) as fp:
        port = fp.ports[0]
        signed = open_link(f"udpout:127.0.0.1:{port}", 255, 190)
        setup_link_signing(signed, key, require_signing=True)
        unsigned = open_link(f"udpout:127.0.0.1:{port}", 255, 191)
        try:
            end = time.monotonic() + 15
            hb = None
            while hb is None and time.monotonic() < end:
                signed.mav.heartbeat_send(6, 8, 0, 0, 0)
                hb = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            assert hb is not None and hb.get_signed()
            # Unsigned: ignored, no ACK, whatever is sent.
            for _ in range(3):
                unsigned.mav.command_long_send(1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0)
            assert unsigned.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
            signed.mav.command_long_send(1, 1, 176, 0, 1, 2, 0, 0, 0, 0, 0)
            ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
            assert ack is not None and ack.result == 0 and ack.get_signed()
        finally:
            signed.close()
            unsigned.close()
        fp.proc.send_signal(signal.SIGTERM)
        assert fp.proc.wait(10) == 0
    assert '"link_signature_rejected": 3' in fp.log()
