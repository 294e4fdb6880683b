"""WPS.csv (FORMATS.md section 5): both header kinds, and errors that name file, line and column."""

from __future__ import annotations

from pathlib import Path

import pytest

from streetnavd.core.mission import Origin
from streetnavd.errors import InputError
from streetnavd.mission import geodetic_to_ned, ned_to_geodetic
from streetnavd.planning.waypoints_csv import PlannedPoint, parse_waypoints_csv, read_waypoints_csv, write_waypoints_csv

ORIGIN = Origin(56.4690, 84.9480, 120.0)


def test_ned_csv_with_optional_width():
    pts = parse_waypoints_csv("name,north_m,east_m,street_width_m\nA,10.5,-3,12\n# comment\n\nB,-4,7.25,\n", "w.csv")
    assert [(p.name, p.ned(None), p.street_width_m, p.line) for p in pts] == [
        ("A", (10.5, -3.0), 12.0, 2), ("B", (-4.0, 7.25), None, 5)]


def test_latlon_csv_converts_through_the_origin_and_round_trips(tmp_path: Path):
    lat, lon = ned_to_geodetic(-43.6, 20.0, ORIGIN)
    pts = parse_waypoints_csv(f"name,lat_deg,lon_deg\nwp1,{lat!r},{lon!r}\n", "w.csv")
    assert pts[0].ned(ORIGIN) == pytest.approx((-43.6, 20.0), abs=1e-6)
    with pytest.raises(InputError, match=r"w\.csv: line 2: lat/lon waypoints need a mission origin"):
        pts[0].ned(None, "w.csv")
    write_waypoints_csv(tmp_path / "out.csv", [PlannedPoint("wp1", lat_deg=lat, lon_deg=lon, street_width_m=9.5)])
    back = read_waypoints_csv(tmp_path / "out.csv")
    assert geodetic_to_ned(back[0].lat_deg, back[0].lon_deg, ORIGIN) == pytest.approx((-43.6, 20.0), abs=1e-6)
    assert back[0].street_width_m == 9.5


@pytest.mark.parametrize(("text", "message"), [
    ("", r"w\.csv: empty"),
    ("name,x,y\nA,1,2\n", r"w\.csv: line 1: header must have name,north_m,east_m or name,lat_deg,lon_deg"),
    ("name,north_m,east_m,lat_deg\nA,1,2,3\n", r"line 1: header must have .*\(not both\)"),
    ("name,north_m,east_m,speed\nA,1,2,3\n", r"line 1: unknown column\(s\) speed"),
    ("name,north_m,east_m\nA,1,2\nB,x,3\n", r"w\.csv: line 3: column north_m: not a number: 'x'"),
    ("name,north_m,east_m\nA,1,nan\n", r"line 2: column east_m: not a finite number"),
    ("name,north_m,east_m\nA,1\n", r"line 2: 2 fields, header has 3"),
    ("name,north_m,east_m\nA,1,2\nA,3,4\n", r"line 3: duplicate name 'A' \(also line 2\)"),
    ("name,north_m,east_m\n,1,2\n", r"line 2: column name: empty"),
    ("name,lat_deg,lon_deg\nA,95,2\n", r"line 2: column lat_deg: 95.0 is outside -90..90"),
    ("name,north_m,east_m,street_width_m\nA,1,2,0.2\n", r"line 2: column street_width_m: 0.2 m is not a street"),
    ("name,north_m,east_m\n", r"w\.csv: no waypoints after the header"),
])
def test_csv_errors(text: str, message: str):
    with pytest.raises(InputError, match=message):
        parse_waypoints_csv(text, "w.csv")


def test_missing_file(tmp_path: Path):
    with pytest.raises(InputError, match=r"nope\.csv: no such file"):
        read_waypoints_csv(tmp_path / "nope.csv")
