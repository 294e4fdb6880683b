"""tools/tilt_sources.py: each case removes what it says, and a bad case is refused before any flight."""

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("tilt_sources", ROOT / "tools" / "tilt_sources.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_cases_remove_one_source_after_another():
    t = _tool()
    cs = {c: t._case_settings(c) for c in t.CASES}
    assert cs["flown"] == {"truth": False, "tight": False, "perfect_compass": False, "ekf": {}}
    assert cs["truth_sent"]["truth"] and not cs["truth_sent"]["tight"]
    assert cs["truth_tight"]["tight"] and not cs["truth_tight"]["perfect_compass"]
    assert cs["no_compass_error"]["perfect_compass"] and not cs["no_compass_error"]["ekf"]
    assert cs["perfect_imu"]["ekf"] == t.PERFECT_IMU and cs["perfect_imu"]["perfect_compass"]
    assert cs["no_gyro_bias"] == {"truth": False, "tight": False, "perfect_compass": False,
                                  "ekf": {"gyro_bias_std_rad_s": 0.0}}
    assert cs["no_bias_states"]["ekf"] == {"learn_xy_gyro_bias": False} and not cs["no_bias_states"]["truth"]


def test_an_unknown_case_is_refused_at_once():
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "tilt_sources.py"), "--cases", "flown,nope"],
                         check=False, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "nope" in out.stderr
