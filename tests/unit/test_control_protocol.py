"""Control protocol pieces without a daemon: framing, the access policy, socket paths, the config section."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import yaml

from streetnavd.config import ControlConfig, load_config, parse_config
from streetnavd.errors import ValidationError
from streetnavd.onboard.control.paths import SYSTEMD_SOCKET, client_socket_path, daemon_socket_path
from streetnavd.onboard.control.peercred import AccessPolicy, PeerCredentials, peer_credentials
from streetnavd.onboard.control.protocol import MAX_LINE_BYTES, ProtocolError, command_of, decode, encode
from streetnavd.onboard.control.store import safe_relative_path

ROOT = Path(__file__).resolve().parents[2]


def test_a_message_is_one_line_of_json_whatever_its_strings_hold():
    msg = {"cmd": "mission.upload", "yaml": "name: a\nwaypoints:\n  - {x: 1}\n", "name": "caf\u00e9.yaml"}
    line = encode(msg)
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    assert decode(line) == msg


@pytest.mark.parametrize(("line", "code"), [
    (b"not json\n", "bad_request"), (b"[1, 2]\n", "bad_request"), (b"\xff\xfe\n", "bad_request"),
    (b'"just a string"\n', "bad_request"), (b" " * (MAX_LINE_BYTES + 1), "too_large"),
])
def test_undecodable_lines_are_protocol_errors_with_a_code(line, code):
    with pytest.raises(ProtocolError) as err:
        decode(line)
    assert err.value.code == code


def test_unknown_commands_are_named_in_the_refusal():
    with pytest.raises(ProtocolError, match=r"unknown cmd 'reboot' \(known: status, mission.show, mission.upload\)"):
        command_of({"cmd": "reboot"})
    assert command_of({"cmd": "status"}) == "status"


def test_not_a_number_cannot_be_sent():
    with pytest.raises(ValueError):
        encode({"x": float("nan")})  # JSON has no NaN; the peer could not parse it


def test_the_policy_admits_the_owner_the_group_and_root_only():
    policy = AccessPolicy(owner_uid=990, group_gid=990)
    assert policy.allows(PeerCredentials(1, 990, 990))
    assert policy.allows(PeerCredentials(1, 0, 0))
    assert policy.allows(PeerCredentials(1, 1000, 990))  # primary group
    assert policy.allows(PeerCredentials(1, 1000, 1000, (27, 990)))  # supplementary group
    assert not policy.allows(PeerCredentials(1, 1000, 1000, (27, 100)))
    assert not policy.allows(PeerCredentials(1, 65534, 65534))
    assert "uid 65534" in policy.why_refused(PeerCredentials(1, 65534, 65534))


def test_peer_credentials_of_a_socketpair_are_this_process():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    with a, b:
        cred = peer_credentials(a)
    assert (cred.pid, cred.uid, cred.gid) == (os.getpid(), os.geteuid(), os.getegid())
    assert set(cred.groups) == set(os.getgroups())


def test_socket_paths_daemon_and_client():
    assert daemon_socket_path(Path("/x/c.sock"), Path("/s"), {"RUNTIME_DIRECTORY": "/run/a"}) == Path("/x/c.sock")
    assert daemon_socket_path(None, Path("/s"), {"RUNTIME_DIRECTORY": "/run/a:/run/b"}) == Path("/run/a/control.sock")
    assert daemon_socket_path(None, Path("/s"), {}) == Path("/s/control.sock")
    assert daemon_socket_path(None, None, {}) is None
    assert client_socket_path(Path("/given"), {"STREETNAVD_SOCKET": "/env"}) == Path("/given")
    assert client_socket_path(None, {"STREETNAVD_SOCKET": "/env"}) == Path("/env")
    assert client_socket_path(None, {}) == SYSTEMD_SOCKET == Path("/run/streetnavd/control.sock")


@pytest.mark.parametrize("name", ["../x.png", "/etc/passwd", "a/../../b.png", "", ".hidden/x.png",
                                  "mission.yaml", "a/b/c/d/e.png", "sp ace.png"])
def test_template_names_that_could_leave_the_upload_are_refused(name):
    with pytest.raises(ProtocolError):
        safe_relative_path(name)


def test_template_names_that_stay_inside_are_kept():
    assert str(safe_relative_path("landmarks/00-wp1.png")) == "landmarks/00-wp1.png"


def test_control_section_of_the_config(tmp_path):
    src = tmp_path / "c.yaml"
    cfg = parse_config({"control": {"socket": "run/c.sock", "group": "operators"}}, src)
    assert cfg.control == ControlConfig(tmp_path / "run" / "c.sock", "operators")
    assert parse_config({"control": {"group": 4242}}, src).control.group == "4242"
    assert parse_config({}, src).control == ControlConfig()
    with pytest.raises(ValidationError) as err:
        parse_config({"control": {"sockets": "x", "group": ""}}, src)
    text = str(err.value)
    assert "control.sockets: unknown key" in text and "control.group: must be a non-empty string" in text


def test_the_documented_config_lists_the_control_keys_at_their_defaults():
    data = yaml.safe_load((ROOT / "config" / "streetnavd.yaml").read_text())
    assert data["control"] == {"socket": None, "group": None}
    assert load_config(ROOT / "config" / "streetnavd.yaml").control == ControlConfig()


def test_the_unit_gives_the_daemon_a_private_runtime_directory_for_the_socket():
    lines = [ln.strip() for ln in (ROOT / "systemd" / "streetnavd.service").read_text().splitlines()]
    assert "RuntimeDirectory=streetnavd" in lines and "RuntimeDirectoryMode=0750" in lines
    assert "DynamicUser=yes" in lines  # the daemon runs unprivileged
