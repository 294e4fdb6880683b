"""Mission files: good ones load typed; every bad one fails naming the file and the field."""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from streetnavd.core.mission import Guidance
from streetnavd.errors import InputError, ValidationError
from streetnavd.mission import load_mission, ned_to_geodetic, write_mission

GOOD = """
name: demo
origin: {lat_deg: 56.4690, lon_deg: 84.9480, alt_m: 120.0}
altitude_m: 100.0
start: {north_m: 0.0, east_m: 0.0, yaw_deg: 90.0}
guidance: {cruise_speed_m_s: 8.0, thr1_m: 25.0}
waypoints:
  - name: wp1
    north_m: 60.0
    east_m: 20.0
    landmark: {template: landmarks/wp1.png, gsd_m_px: 0.2, street_width_m: 12.0}
  - name: wp2
    lat_deg: 56.4700
    lon_deg: 84.9490
  - name: wp3
    north_m: -10
    east_m: 5
"""


@pytest.fixture
def mission_dir(tmp_path: Path) -> Path:
    (tmp_path / "landmarks").mkdir()
    tpl = np.random.default_rng(0).integers(0, 255, (100, 100), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "landmarks" / "wp1.png"), tpl)
    (tmp_path / "landmarks" / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    cv2.imwrite(str(tmp_path / "landmarks" / "tiny.png"), tpl[:8, :8])
    (tmp_path / "bad_streets.json").write_text('{"intersections": []}')
    return tmp_path


def _write(d: Path, text: str, name: str = "m.yaml") -> Path:
    p = d / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_mission_loads_typed_with_defaults(mission_dir):
    m = load_mission(_write(mission_dir, GOOD))
    assert m.name == "demo" and m.altitude_m == 100.0
    assert m.guidance == Guidance(cruise_speed_m_s=8.0, min_speed_m_s=4.0, thr1_m=25.0, thr2_m=1.0)
    assert m.start_yaw_rad == pytest.approx(math.pi / 2)
    wp1, wp2, wp3 = m.waypoints
    assert (wp1.north_m, wp1.east_m) == (60.0, 20.0)
    assert wp1.landmark.template.shape == (100, 100)
    assert wp1.landmark.template_path == (mission_dir / "landmarks" / "wp1.png").resolve()
    # 0.001 deg of latitude is about 111.3 m north; 0.001 deg of longitude at 56.47 N about 61.6 m east.
    assert wp2.north_m == pytest.approx(111.3, abs=0.5)
    assert wp2.east_m == pytest.approx(61.6, abs=0.5)
    assert wp2.landmark is None and isinstance(wp3.north_m, float)
    expected = math.hypot(60, 20) + math.hypot(wp2.north_m - 60, wp2.east_m - 20) + math.hypot(
        wp2.north_m + 10, wp2.east_m - 5)
    assert m.path_length_m == pytest.approx(expected)
    assert "3 waypoints" in m.summary() and "1 landmarks" in m.summary()


def test_geodetic_round_trip(mission_dir):
    m = load_mission(_write(mission_dir, GOOD))
    lat, lon = ned_to_geodetic(m.waypoints[1].north_m, m.waypoints[1].east_m, m.origin)
    assert (lat, lon) == pytest.approx((56.4700, 84.9490), abs=1e-9)


def test_written_mission_loads_back_identical(mission_dir, tmp_path_factory):
    m = load_mission(_write(mission_dir, GOOD))
    out = tmp_path_factory.mktemp("out") / "copy.yaml"
    write_mission(out, m)
    m2 = load_mission(out)
    assert [(w.name, w.north_m, w.east_m) for w in m2.waypoints] == [(w.name, w.north_m, w.east_m) for w in m.waypoints]
    assert m2.start_yaw_rad == m.start_yaw_rad
    assert m2.guidance == m.guidance and m2.waypoints[0].landmark.template_path == m.waypoints[0].landmark.template_path


def test_a_street_map_loads_and_is_written_back(mission_dir, tmp_path_factory):
    streets = {"streets": [{"name": "A1", "north0_m": -50.0, "east0_m": 0.0, "north1_m": 150.0, "east1_m": 0.0,
                            "width_m": 12.0}], "intersections": []}
    (mission_dir / "streets.json").write_text(json.dumps(streets))
    m = load_mission(_write(mission_dir, "streets: streets.json\n" + GOOD))
    assert len(m.street_map) == 1 and m.street_map.segments[0].width_m == 12.0
    assert m.streets_path == (mission_dir / "streets.json").resolve()
    out = tmp_path_factory.mktemp("out2") / "copy.yaml"
    write_mission(out, m)
    again = load_mission(out)
    assert again.streets_path == m.streets_path and again.street_map.segments == m.street_map.segments


WP = "  - {name: a, north_m: 1, east_m: 2}\n"
HEAD = "altitude_m: 100\nwaypoints:\n"

BAD = {
    "missing altitude": ("waypoints:\n" + WP, "altitude_m", "is required"),
    "missing waypoints": ("altitude_m: 100\n", "waypoints", "is required"),
    "empty waypoint list": ("altitude_m: 100\nwaypoints: []\n", "waypoints", "must not be empty"),
    "waypoints not a list": ("altitude_m: 100\nwaypoints: {a: 1}\n", "waypoints", "must be a list"),
    "altitude wrong type": ("altitude_m: high\nwaypoints:\n" + WP, "altitude_m", "must be a number"),
    "altitude negative": ("altitude_m: -5\nwaypoints:\n" + WP, "altitude_m", "must be positive"),
    "altitude NaN": ("altitude_m: .nan\nwaypoints:\n" + WP, "altitude_m", "must be finite"),
    "altitude infinite": ("altitude_m: .inf\nwaypoints:\n" + WP, "altitude_m", "must be finite"),
    "numeric string": (HEAD + "  - {name: a, north_m: '12', east_m: 2}\n", "waypoints[0].north_m",
                       "must be a number"),
    "boolean as number": (HEAD + "  - {name: a, north_m: yes, east_m: 2}\n", "waypoints[0].north_m",
                          "must be a number"),
    "unknown top-level key": ("altitude_m: 100\nspeed: 3\nwaypoints:\n" + WP, "speed", "unknown key"),
    "unknown waypoint key": (HEAD + "  - {name: a, north_m: 1, east_m: 2, alt: 3}\n", "waypoints[0].alt",
                             "unknown key"),
    "missing east": (HEAD + "  - {name: a, north_m: 1}\n", "waypoints[0].east_m", "is required"),
    "missing name": (HEAD + "  - {north_m: 1, east_m: 2}\n", "waypoints[0].name", "is required"),
    "duplicate names": (HEAD + WP + WP, "waypoints[1].name", "duplicate name"),
    "no position": (HEAD + "  - {name: a}\n", "waypoints[0]", "needs a position"),
    "both ned and latlon": (HEAD + "  - {name: a, north_m: 1, east_m: 2, lat_deg: 56, lon_deg: 84}\n",
                            "waypoints[0]", "not both"),
    "latlon without origin": (HEAD + "  - {name: a, lat_deg: 56.47, lon_deg: 84.95}\n", "waypoints[0].lat_deg",
                              "need a mission origin"),
    "latitude out of range": ("origin: {lat_deg: 95, lon_deg: 84}\n" + HEAD + WP, "origin.lat_deg",
                              "at most 90"),
    "zero gsd": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                 "{template: landmarks/wp1.png, gsd_m_px: 0, street_width_m: 12}}\n",
                 "waypoints[0].landmark.gsd_m_px", "must be positive"),
    "negative gsd": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                     "{template: landmarks/wp1.png, gsd_m_px: -0.2, street_width_m: 12}}\n",
                     "waypoints[0].landmark.gsd_m_px", "must be positive"),
    "missing template": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                         "{template: landmarks/none.png, gsd_m_px: 0.2, street_width_m: 12}}\n",
                         "waypoints[0].landmark.template", "not found"),
    "unreadable template": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                            "{template: landmarks/broken.png, gsd_m_px: 0.2, street_width_m: 12}}\n",
                            "waypoints[0].landmark.template", "not a readable image"),
    "tiny template": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                      "{template: landmarks/tiny.png, gsd_m_px: 0.2, street_width_m: 12}}\n",
                      "waypoints[0].landmark.template", "at least 16 px"),
    "landmark without width": (HEAD + "  - {name: a, north_m: 1, east_m: 2, landmark: "
                               "{template: landmarks/wp1.png, gsd_m_px: 0.2}}\n",
                               "waypoints[0].landmark.street_width_m", "is required"),
    "thr2 not below thr1": ("guidance: {thr1_m: 5, thr2_m: 6}\n" + HEAD + WP, "guidance.thr2_m",
                            "smaller than guidance.thr1_m"),
    "min speed above cruise": ("guidance: {cruise_speed_m_s: 3}\n" + HEAD + WP, "guidance.min_speed_m_s",
                               "must not exceed"),
    "bad on_complete": ("guidance: {on_complete: crash}\n" + HEAD + WP, "guidance.on_complete",
                        "must be one of"),
    "top level is a list": ("- 1\n- 2\n", "(top level)", "must be a mapping"),
    "missing street map": ("streets: none.json\n" + HEAD + WP, "streets", "no such file"),
    "street map not JSON": ("streets: landmarks/broken.png\n" + HEAD + WP, "streets", "not a readable JSON"),
    "street map without streets": ("streets: bad_streets.json\n" + HEAD + WP, "streets", "needs a list 'streets'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_mission_fails_naming_file_and_field(mission_dir, case):
    text, field_path, message = BAD[case]
    path = _write(mission_dir, text, name=f"bad_{case.replace(' ', '_')}.yaml")
    with pytest.raises(ValidationError) as info:
        load_mission(path)
    err = info.value
    assert str(path) in str(err)
    matching = [e for e in err.errors if (e.path or "(top level)") == field_path]
    assert matching, f"no error for {field_path}; got {[(e.path, e.message) for e in err.errors]}"
    assert any(message in e.message for e in matching), [e.message for e in matching]


def test_all_errors_are_reported_at_once(mission_dir):
    path = _write(mission_dir, "altitude_m: -1\nfoo: 1\nwaypoints:\n  - {name: a, north_m: x, east_m: 2}\n")
    with pytest.raises(ValidationError) as info:
        load_mission(path)
    assert {e.path for e in info.value.errors} == {"altitude_m", "foo", "waypoints[0].north_m"}


@pytest.mark.parametrize(("text", "message"), [
    ("altitude_m: [1,\n", "not valid YAML"),
    ("altitude_m: 1\naltitude_m: 2\nwaypoints: []\n", "duplicate key"),
])
def test_yaml_syntax_problems_name_the_file(mission_dir, text, message):
    path = _write(mission_dir, text)
    with pytest.raises(InputError, match=message) as info:
        load_mission(path)
    assert str(path) in str(info.value)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_mission(tmp_path / "nope.yaml")


def test_a_waypoint_tens_of_kilometres_away_is_refused(tmp_path):
    from streetnavd.errors import ValidationError
    from streetnavd.mission import load_mission

    for where in ("north_m: 1000000000.0\n    east_m: 0.0", "lat_deg: 57.5\n    lon_deg: 84.948"):
        f = tmp_path / "far.yaml"
        f.write_text("name: far\naltitude_m: 100\norigin: {lat_deg: 56.469, lon_deg: 84.948, alt_m: 120}\n"
                     f"waypoints:\n  - name: a\n    {where}\n")
        with pytest.raises(ValidationError) as exc:
            load_mission(f)
        assert "waypoints[0]" in str(exc.value) and ("at most 50000" in str(exc.value) or "km" in str(exc.value))


def test_a_yaml_syntax_error_names_the_file_and_line(tmp_path):
    from streetnavd.errors import InputError
    from streetnavd.mission import load_mission

    f = tmp_path / "broken.yaml"
    f.write_text("name: x\naltitude_m: [1,\n")
    with pytest.raises(InputError) as exc:
        load_mission(f)
    assert str(exc.value).startswith(f"{f}:3:") and "unicode string" not in str(exc.value)
