"""``streetnavd mission import``: QGroundControl .plan and WPL 110 files to mission YAML, and clear errors."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest

from streetnavd.cli import main
from streetnavd.core.mission import Origin
from streetnavd.mission import load_mission, ned_to_geodetic
from streetnavd.planning.waypoints_csv import read_waypoints_csv

HOME = Origin(56.4690, 84.9480, 120.0)
TRUE_NED = [(-43.6, -2.5), (-59.5, 56.5), (-61.7, 95.3)]  # where the waypoints are meant to be


def _latlon(n: float, e: float) -> tuple[float, float]:
    return ned_to_geodetic(n, e, HOME)


def _simple(cmd: int, lat: float, lon: float, alt: float, frame: int = 3, p2: float = 0.0) -> dict:
    return {"autoContinue": True, "command": cmd, "doJumpId": 1, "frame": frame,
            "params": [0, p2, 0, None, lat, lon, alt], "type": "SimpleItem", "AltitudeMode": 1}


def _plan() -> dict:
    wps = [_latlon(*ne) for ne in TRUE_NED]
    survey = {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
              "TransectStyleComplexItem": {"Items": [_simple(16, *wps[2], 80.0)], "CameraCalc": {}},
              "polygon": []}
    return {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2}, "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "cruiseSpeed": 15, "firmwareType": 3, "hoverSpeed": 5, "vehicleType": 2, "version": 2,
            "plannedHomePosition": [HOME.lat_deg, HOME.lon_deg, HOME.alt_m],
            "items": [
                _simple(22, 0, 0, 80.0),  # take-off to 80 m
                _simple(16, *wps[0], 80.0),
                _simple(178, 0, 0, 0, frame=2, p2=7.5),  # DO_CHANGE_SPEED 7.5 m/s
                _simple(16, *wps[1], HOME.alt_m + 80.0, frame=0),  # AMSL altitude
                _simple(206, 0, 0, 0, frame=2),  # DO_SET_CAM_TRIGG_DIST: not a position
                survey,
                _simple(20, 0, 0, 0, frame=2),  # RTL
            ],
        },
    }


def _check_waypoints(mission, with_home: bool) -> None:
    assert mission.origin is not None
    assert (mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m) == pytest.approx(
        (HOME.lat_deg, HOME.lon_deg, HOME.alt_m))
    got = [(w.north_m, w.east_m) for w in mission.waypoints]
    want = [*TRUE_NED, (0.0, 0.0)] if with_home else TRUE_NED
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g == pytest.approx(w, abs=0.01)
    assert mission.altitude_m == pytest.approx(80.0)
    assert (mission.start_north_m, mission.start_east_m) == (0.0, 0.0)


def test_plan_import_writes_a_valid_mission_and_csv(tmp_path: Path, capsys):
    plan = tmp_path / "survey.plan"
    plan.write_text(json.dumps(_plan(), indent=2))
    out, csv = tmp_path / "base.yaml", tmp_path / "wps.csv"
    assert main(["mission", "import", str(plan), "--out", str(out), "--csv", str(csv)]) == 0
    err = capsys.readouterr().err
    assert "command 206 skipped" in err and "return to launch" in err
    mission = load_mission(out)
    _check_waypoints(mission, with_home=True)
    assert mission.guidance.cruise_speed_m_s == 7.5
    assert mission.guidance.on_complete == "land"
    assert [w.name for w in mission.waypoints] == ["wp1", "wp2", "wp3", "home"]
    pts = read_waypoints_csv(csv)
    assert [p.name for p in pts] == ["wp1", "wp2", "wp3", "home"]
    assert [p.ned(HOME) for p in pts[:3]] == [pytest.approx(ne, abs=0.01) for ne in TRUE_NED]


def _wpl_rows() -> list[str]:
    rows = [f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME.lat_deg}\t{HOME.lon_deg}\t{HOME.alt_m}\t1",
            "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t80\t1"]
    for i, ne in enumerate(TRUE_NED, start=2):
        lat, lon = _latlon(*ne)
        rows.append(f"{i}\t0\t3\t16\t0\t0\t0\t0\t{lat!r}\t{lon!r}\t80.000000\t1")
    return rows


def test_wpl_import_to_stdout(tmp_path: Path, capsys):
    f = tmp_path / "m.waypoints"
    f.write_text("QGC WPL 110\n" + "\n".join(_wpl_rows()) + "\n")
    assert main(["mission", "import", str(f)]) == 0
    text = capsys.readouterr().out
    (tmp_path / "m.yaml").write_text(text)
    mission = load_mission(tmp_path / "m.yaml")
    _check_waypoints(mission, with_home=False)
    assert mission.guidance.on_complete == "hover"


def _bad_plan(mutate) -> str:
    doc = copy.deepcopy(_plan())
    mutate(doc)
    return json.dumps(doc, indent=2)


@pytest.mark.parametrize(("text", "message"), [
    ('{"fileType": "Plan",\n "mission": [1, 2,,]}', r"x\.plan: line 2: not valid JSON"),
    (_bad_plan(lambda d: d.update(fileType="Fence")), r"x\.plan: fileType: expected 'Plan'"),
    (_bad_plan(lambda d: d["mission"].pop("plannedHomePosition")), r"x\.plan: mission\.plannedHomePosition: expected"),
    (_bad_plan(lambda d: d["mission"]["items"][1]["params"].pop()),
     r"x\.plan: mission\.items\[1\]\.params: expected a list of 7 numbers"),
    (_bad_plan(lambda d: d["mission"]["items"][3]["params"].__setitem__(4, "north")),
     r"x\.plan: mission\.items\[3\]\.params\[4\]: expected a number, got 'north'"),
    (_bad_plan(lambda d: d["mission"]["items"][1]["params"].__setitem__(4, 123.0)),
     r"x\.plan: mission\.items\[1\]: latitude 123.0 is outside"),
    (_bad_plan(lambda d: d["mission"]["items"][5]["TransectStyleComplexItem"]["Items"][0].pop("command")),
     r"mission\.items\[5\]\.TransectStyleComplexItem\.Items\[0\]\.command: missing"),
    (_bad_plan(lambda d: d["mission"].update(items=[_simple(22, 0, 0, 50)])), r"x\.plan: \(mission\): no waypoints"),
])
def test_malformed_plan_is_refused_with_the_field(tmp_path: Path, capsys, text: str, message: str):
    f = tmp_path / "x.plan"
    f.write_text(text)
    assert main(["mission", "import", str(f), "--out", str(tmp_path / "out.yaml")]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not (tmp_path / "out.yaml").exists()


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda rows: ["QGC WPL 100", *rows], r"m\.waypoints: line 1: unsupported WPL version '100'"),
    (lambda rows: ["QGC", *rows], r"line 1: expected the header 'QGC WPL 110'"),
    (lambda rows: ["QGC WPL 110", rows[0], rows[1], rows[2].replace("\t1", "", 1)], r"m\.waypoints: line 4: 11 fields"),
    (lambda rows: ["QGC WPL 110", rows[0], rows[1].replace("80", "high")], r"line 3: p1\.\.p4, lat, lon, alt must be"),
    (lambda rows: ["QGC WPL 110", rows[0], rows[2]], r"line 3: seq 2, expected 1"),
    (lambda rows: ["QGC WPL 110", rows[0], rows[1]], r"\(mission\): no waypoints with a position"),
])
def test_malformed_wpl_names_the_line(tmp_path: Path, capsys, mutate, message: str):
    f = tmp_path / "m.waypoints"
    f.write_text("\n".join(mutate(_wpl_rows())) + "\n")
    assert main(["mission", "import", str(f)]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
