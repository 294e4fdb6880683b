"""Daemon configuration: defaults, overrides, and field-path errors."""

from __future__ import annotations

import pytest

from streetnavd.config import load_config
from streetnavd.errors import ValidationError


def _write(tmp_path, text):
    p = tmp_path / "streetnavd.yaml"
    p.write_text(text)
    return p


def test_empty_config_gives_documented_defaults(tmp_path):
    cfg = load_config(_write(tmp_path, ""))
    assert cfg.mavlink.url == "udpout:127.0.0.1:14550"
    assert cfg.mavlink.component_id == 191 and cfg.mavlink.setpoint_rate_hz == 15.0
    assert cfg.camera.source == "opencv" and not cfg.flight.auto_takeoff


def test_paths_resolve_relative_to_the_file(tmp_path):
    cfg = load_config(_write(tmp_path, "mission: m.yaml\ncamera: {source: folder, folder: imgs, device: 2}\n"
                                       "mavlink: {url: 'serial:/dev/serial0:921600'}\n"))
    assert cfg.mission == tmp_path / "m.yaml"
    assert cfg.camera.folder == tmp_path / "imgs" and cfg.camera.device == "2"
    assert cfg.mavlink.url == "serial:/dev/serial0:921600"


def test_camera_latency_keys(tmp_path):
    cfg = load_config(_write(tmp_path, "camera: {latency_ms: 85, estimate_latency: false}\n"))
    assert cfg.camera.latency_ms == 85.0 and cfg.camera.estimate_latency is False
    default = load_config(_write(tmp_path, ""))
    assert default.camera.latency_ms == 0.0 and default.camera.estimate_latency is True


def test_the_rolling_shutter_is_the_camera_models_readout(tmp_path):
    from streetnavd.commands.run import camera_model_of

    cfg = load_config(_write(tmp_path, "camera: {source: sim, rolling_shutter_ms: 18.5}\n"))
    assert cfg.camera.rolling_shutter_ms == 18.5
    assert camera_model_of(cfg).readout_s == pytest.approx(0.0185)
    (tmp_path / "camera.yaml").write_text("{width: 320, height: 240, fx: 400, fy: 400, cx: 160, cy: 120}\n")
    cfg = load_config(_write(tmp_path, "camera: {calibration: camera.yaml, rolling_shutter_ms: 30}\n"))
    assert camera_model_of(cfg).readout_s == pytest.approx(0.030) and camera_model_of(cfg).height_px == 240
    default = load_config(_write(tmp_path, "camera: {source: sim}\n"))
    assert default.camera.rolling_shutter_ms == 0.0 and camera_model_of(default).readout_s == 0.0


@pytest.mark.parametrize(("text", "field", "message"), [
    ("mavlink: {url: 'udp://1.2.3.4:5'}\n", "mavlink.url", "SCHEME:HOST:PORT"),
    ("mavlink: {url: 'serial:/dev/ttyS0'}\n", "mavlink.url", "serial:DEVICE:BAUD"),
    ("mavlink: {system_id: 300}\n", "mavlink.system_id", "at most 254"),
    ("mavlink: {estimate: gps}\n", "mavlink.estimate", "must be one of"),
    ("mavlink: {setpoint_rate_hz: 1}\n", "mavlink.setpoint_rate_hz", "at least 2"),
    ("mavlink: {signing: {require: true}}\n", "mavlink.signing.require", "needs mavlink.signing.key_file"),
    ("camera: {source: usb}\n", "camera.source", "must be one of"),
    ("camera: {source: folder}\n", "camera.folder", "is required"),
    ("camera: {latency_ms: 900}\n", "camera.latency_ms", "at most 250"),
    ("camera: {estimate_latency: 1}\n", "camera.estimate_latency", "true or false"),
    ("camera: {rolling_shutter_ms: -2}\n", "camera.rolling_shutter_ms", "at least 0"),
    ("flight: {auto_takeoff: 'yes'}\n", "flight.auto_takeoff", "true or false"),
    ("flight: {camera_fail_action: crash}\n", "flight.camera_fail_action", "must be one of"),
    ("logging: {level: loud}\n", "logging.level", "must be one of"),
    ("colour: blue\n", "colour", "unknown key"),
])
def test_bad_config_names_the_field(tmp_path, text, field, message):
    path = _write(tmp_path, text)
    with pytest.raises(ValidationError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert any(e.path == field and message in e.message for e in info.value.errors), info.value.errors
