"""The shipped daemon configs and ``streetnavd config check``."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from streetnavd.cli import main
from streetnavd.config import SAFETY_KEYS, DaemonConfig, load_config
from streetnavd.errors import ValidationError

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "config").glob("*.yaml"))


def test_the_four_configs_are_there():
    assert {p.name for p in CONFIGS} >= {"streetnavd.yaml", "raspberry-pi.yaml", "sitl.yaml", "sim.yaml"}


@pytest.mark.parametrize("path", [p for p in CONFIGS if p.name != "streetnavd.yaml"], ids=lambda p: p.name)
def test_shipped_configs_pass_config_check(path, capsys):
    assert main(["config", "check", str(path)]) == 0, capsys.readouterr().err
    assert f"{path}: ok" in capsys.readouterr().out


def test_the_reference_config_is_refused_until_it_names_a_calibration(tmp_path, capsys):
    # streetnavd.yaml lists the defaults; run refuses it (opencv needs camera.calibration), so
    # the check does too, saying what to fill in. With a calibration it passes.
    ref = ROOT / "config" / "streetnavd.yaml"
    assert main(["config", "check", str(ref)]) == 2
    err = capsys.readouterr().err
    assert "1 error(s)" in err and "camera.calibration: is required for camera.source opencv" in err
    filled = tmp_path / "streetnavd.yaml"
    filled.write_text(ref.read_text().replace("calibration: null", "calibration: /etc/streetnavd/camera.yaml"))
    assert main(["config", "check", str(filled)]) == 0
    assert f"{filled}: ok" in capsys.readouterr().out


def test_documented_defaults_are_the_defaults():
    """streetnavd.yaml lists every key with the value the daemon uses when the key is absent."""
    cfg = load_config(ROOT / "config" / "streetnavd.yaml")
    assert cfg == DaemonConfig(source=cfg.source)
    data = yaml.safe_load((ROOT / "config" / "streetnavd.yaml").read_text())
    assert set(data) == {"mavlink", "camera", "mission", "flight", "safety", "logging", "state_dir", "control"}
    assert set(data["mavlink"]) == {"url", "system_id", "component_id", "estimate", "setpoint_rate_hz",
                                    "heartbeat_timeout_s", "yaw_source", "estimate_error_floor_m", "hold_error_floor_m",
                                    "tilt_error_deg", "tilt_error_correlation_s", "reanchor_jump_m", "signing"}
    assert set(data["camera"]) == {"source", "device", "folder", "fps", "calibration", "sim_seed", "latency_ms",
                                   "estimate_latency", "rolling_shutter_ms"}
    assert set(data["flight"]) == {"auto_takeoff", "takeoff_alt_m", "on_complete", "hold"}
    assert set(data["safety"]) == set(SAFETY_KEYS)


def test_example_configs_say_what_they_are_for():
    pi = load_config(ROOT / "config" / "raspberry-pi.yaml")
    assert pi.mavlink.url == "serial:/dev/serial0:921600"
    assert pi.camera.source == "opencv" and pi.camera.calibration is not None
    assert str(pi.logging.dir) == "/var/log/streetnavd" and str(pi.state_dir) == "/var/lib/streetnavd"
    assert not pi.flight.auto_takeoff
    sitl = load_config(ROOT / "config" / "sitl.yaml")
    assert sitl.camera.source == "sim" and sitl.mavlink.url.endswith(":5760") and sitl.flight.auto_takeoff
    sim = load_config(ROOT / "config" / "sim.yaml")
    assert sim.camera.source == "sim" and sim.mavlink.url == "udpout:127.0.0.1:14550"
    assert sim.mission == (ROOT / "config" / "../out/world/scenario/mission.yaml")


def test_config_check_prints_every_error_with_its_field_path(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mavlink:\n  url: udp://127.0.0.1:14550\n  setpoint_rate_hz: 500\ncamera:\n  source: webcam\n"
                   "flight:\n  auto_takeof: true\n")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "4 error(s)" in err
    for field in ("mavlink.url", "mavlink.setpoint_rate_hz", "camera.source", "flight.auto_takeof: unknown key"):
        assert field in err


def test_config_check_strict_wants_the_referenced_files(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("camera: {source: opencv, calibration: cam.yaml}\nmission: m.yaml\n")
    assert main(["config", "check", str(cfg)]) == 0
    assert "note: mission" in capsys.readouterr().out
    assert main(["config", "check", "--strict", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "mission:" in err and "camera.calibration:" in err
    (tmp_path / "cam.yaml").write_text("width: 80\nheight: 60\nfx: 70\nfy: 70\ncx: 40\ncy: 30\n")
    (tmp_path / "m.yaml").write_text("name: t\naltitude_m: 50\nwaypoints:\n  - {name: a, north_m: 10, east_m: 0}\n")
    assert main(["config", "check", "--strict", str(cfg)]) == 0
    (tmp_path / "m.yaml").write_text("name: t\naltitude_m: -5\nwaypoints: []\n")
    assert main(["config", "check", "--strict", str(cfg)]) == 2
    assert "altitude_m" in capsys.readouterr().err


def test_the_hold_keys_reach_the_navigator_and_the_daemon(tmp_path):
    from streetnavd.commands.run import nav_config_of

    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("mavlink: {hold_error_floor_m: 9}\nflight: {hold: velocity}\n")
    cfg = load_config(cfg_file)
    assert cfg.mavlink.hold_error_floor_m == 9.0 and not nav_config_of(cfg).hold_by_position
    # The position hold is the default since session 23 (docs/arducopter.md 4f).
    assert nav_config_of(load_config(ROOT / "config" / "streetnavd.yaml")).hold_by_position
    cfg_file.write_text("mavlink: {reanchor_jump_m: 0}\n")
    assert nav_config_of(load_config(cfg_file)).estimator.reanchor_jump_m == 0.0
    assert nav_config_of(load_config(ROOT / "config" / "streetnavd.yaml")).estimator.reanchor_jump_m == 0.5
    cfg_file.write_text("mavlink: {tilt_error_deg: 0.3, tilt_error_correlation_s: 0}\n")
    assert (load_config(cfg_file).mavlink.tilt_error_deg, load_config(cfg_file).mavlink.tilt_error_correlation_s) == (
        0.3, 0.0)
    cfg_file.write_text("mavlink: {tilt_error_deg: -1}\n")
    with pytest.raises(ValidationError, match=r"mavlink\.tilt_error_deg"):
        load_config(cfg_file)
    cfg_file.write_text("flight: {hold: loiter}\n")
    with pytest.raises(ValidationError, match=r"flight\.hold"):
        load_config(cfg_file)
