"""The config's safety section: defaults, validation with field paths, older flight.* keys, CoreSettings."""

from __future__ import annotations

from pathlib import Path

import pytest

from streetnavd.config import SafetyConfig, parse_config
from streetnavd.errors import ValidationError
from streetnavd.onboard.camera.health import FrameHealthConfig
from streetnavd.onboard.daemon import CoreSettings, safety_settings

SRC = Path("/etc/streetnavd/streetnavd.yaml")


def test_defaults_match_the_daemon_and_the_health_check():
    s = parse_config({}, SRC).safety
    assert s == SafetyConfig()
    core = CoreSettings(**safety_settings(s))
    d = CoreSettings()
    assert (core.resume_on_guided, core.camera_timeout_s, core.camera_fail_timeout_s, core.camera_fail_action,
            core.camera_recover_frames) == (d.resume_on_guided, d.camera_timeout_s, d.camera_fail_timeout_s,
                                            d.camera_fail_action, d.camera_recover_frames)
    assert core.frame_health == FrameHealthConfig()


def test_values_reach_the_core_settings():
    cfg = parse_config({"safety": {"resume_on_guided": False, "camera_fail_action": "rtl", "camera_fail_timeout_s": 9,
                                   "frozen_frames": 8, "frozen_mad_dn": 0.25, "black_level_dn": 5,
                                   "saturated_level_dn": 254, "camera_timeout_s": 1.5, "camera_recover_frames": 10}},
                       SRC)
    core = CoreSettings(**safety_settings(cfg.safety))
    assert core.resume_on_guided is False and core.camera_fail_action == "rtl"
    assert core.camera_fail_timeout_s == 9 and core.camera_timeout_s == 1.5 and core.camera_recover_frames == 10
    assert core.frame_health == FrameHealthConfig(frozen_frames=8, frozen_mad_dn=0.25, black_level_dn=5,
                                                  saturated_level_dn=254)


def test_older_flight_keys_still_work_and_safety_wins():
    cfg = parse_config({"flight": {"camera_fail_action": "land", "camera_fail_timeout_s": 7.0}}, SRC)
    assert (cfg.safety.camera_fail_action, cfg.safety.camera_fail_timeout_s) == ("land", 7.0)
    cfg = parse_config({"flight": {"camera_fail_action": "land"}, "safety": {"camera_fail_action": "rtl"}}, SRC)
    assert cfg.safety.camera_fail_action == "rtl"


@pytest.mark.parametrize(("safety", "path"), [
    ({"camera_fail_action": "crash"}, "safety.camera_fail_action"),
    ({"resume_on_guided": "yes"}, "safety.resume_on_guided"),
    ({"frozen_frames": 2.5}, "safety.frozen_frames"),
    ({"frozen_frames": 0}, "safety.frozen_frames"),
    ({"camera_timeout_s": -1}, "safety.camera_timeout_s"),
    ({"camera_fail_timeout_s": 1e9}, "safety.camera_fail_timeout_s"),
    ({"black_level_dn": 200, "saturated_level_dn": 100}, "safety.black_level_dn"),
    ({"frozen_mad": 0.5}, "safety.frozen_mad"),  # unknown key (the name has a unit)
    ([1, 2], "safety"),
])
def test_bad_values_name_their_field(safety, path):
    with pytest.raises(ValidationError) as err:
        parse_config({"safety": safety}, SRC)
    assert any(e.path == path for e in err.value.errors), [e.path for e in err.value.errors]
    assert str(SRC) in str(err.value)
