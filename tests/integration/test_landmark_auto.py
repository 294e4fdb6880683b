"""End to end on the simulated city: ``world`` -> orthophoto -> ``landmark make --auto`` -> ``sim --mission``.

The landmarks are picked by ``landmark make`` itself (junctions of the street map near the path,
rated on the orthophoto); the closed-loop flight then has to use them: the mission completes and
every landmark gives accepted fixes.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest

from streetnavd.cli import main
from streetnavd.mission import load_mission

#: The route to pick landmarks along (NED metres of the seed-0 world): an input of the test, not a result.
PATH = "0,0:-45,-2:-60,57:-62,96:-64,132"


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory) -> Path:
    """``world --seed 0 --no-scenario --map-gap none``, once for both tests (they only read it).

    The flight day's own image as the map: these tests are of the pipeline (world -> landmark make
    -> sim --mission); matching across a map gap is issue 17's (tests/unit/test_map_gap.py)."""
    out = tmp_path_factory.mktemp("landmark-auto") / "world"
    assert main(["world", "--seed", "0", "--out", str(out), "--no-scenario", "--map-gap", "none"]) == 0
    return out


@pytest.mark.slow
def test_auto_landmarks_fly_in_sim(world_dir: Path, tmp_path: Path, capsys):
    out = tmp_path / "mission"
    meta = json.loads((world_dir / "orthophoto.json").read_text())
    origin = "{lat_deg!r},{lon_deg!r},{alt_m!r}".format(**meta["origin"])
    tif = world_dir / "orthophoto.tif"
    ortho_args = [str(tif)] if tif.exists() else [str(world_dir / "orthophoto.png"), "--gsd-m-px",
                                                    str(meta["gsd_m_px"]), "--origin-px",
                                                    ",".join(str(v) for v in meta["origin_px"])]
    capsys.readouterr()
    assert main(["landmark", "make", *ortho_args, "--origin", origin, "--auto", "--streets",
                 str(world_dir / "streets.json"), "--path", PATH, "--count", "3", "--spacing-m", "35",
                 "--out", str(out)]) == 0
    made = capsys.readouterr().out
    mission = load_mission(out / "mission.yaml")
    assert len(mission.waypoints) == 3 and mission.landmark_count == 3
    assert (out / "preview.png").stat().st_size > 0

    # Against the world's truth: each landmark is a junction of its street map, within the corridor,
    # apart from the others, and its template's street width is one of that junction's streets.
    streets = json.loads((world_dir / "streets.json").read_text())
    widths = {s["name"]: s["width_m"] for s in streets["streets"]}
    path = [tuple(float(v) for v in p.split(",")) for p in PATH.split(":")]
    for w in mission.waypoints:
        junction = min(streets["intersections"], key=lambda j: math.hypot(j["north_m"] - w.north_m,
                                                                           j["east_m"] - w.east_m))
        assert math.hypot(junction["north_m"] - w.north_m, junction["east_m"] - w.east_m) < 0.01
        assert any(abs(widths[s] - w.landmark.street_width_m) < 1e-6 for s in junction["streets"])
        assert min(_dist_to_segment(w.north_m, w.east_m, a, b) for a, b in itertools.pairwise(path)) <= 20
    for a, b in itertools.pairwise(mission.waypoints):
        assert math.hypot(a.north_m - b.north_m, a.east_m - b.east_m) >= 35

    report = tmp_path / "report.json"
    assert main(["sim", "--seed", "0", "--mission", str(out / "mission.yaml"), "--report", str(report)]) == 0
    rep = json.loads(report.read_text())
    assert rep["mission_complete"] is True
    fixes = rep["fixes_per_landmark"]
    print(made, "\nfixes per landmark:", fixes, "rejections:", rep["rejections"], "rms", rep["rms_error_m"],
          "max", rep["max_error_m"], "final", rep["final_true_distance_to_last_waypoint_m"])
    assert set(fixes) == {w.name for w in mission.waypoints}
    assert all(n >= 5 for n in fixes.values()), fixes  # measured: 5, 57, 116 (lm1 at the bound)
    # Against truth. Measured (seed 0): 1.66 m from the last landmark at the end (< 2.0 m on the
    # old fake; on the one fitted to ArduCopter the hover holds to 2-3 m: the issue-16 hover
    # regression, docs/arducopter.md and test_vo_outage's xfail); rms 2.01 m, max 4.41 m (lm1's
    # five fixes come late); accepted fixes max 1.48 m.
    assert rep["final_true_distance_to_last_waypoint_m"] < 2.0
    assert rep["rms_error_m"] < 2.3 and rep["max_error_m"] < 5.0
    assert rep["fix_error_m"]["max"] < 1.7


def _dist_to_segment(n: float, e: float, a: tuple[float, float], b: tuple[float, float]) -> float:
    dn, de = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((n - a[0]) * dn + (e - a[1]) * de) / (dn * dn + de * de)))
    return math.hypot(n - (a[0] + t * dn), e - (a[1] + t * de))


#: A start at a junction of the seed-0 world that rates well (an input of the test).
BASE_MISSION = """\
name: start-test
origin: {lat_deg: 56.469, lon_deg: 84.948, alt_m: 120.0}
altitude_m: 100.0
start: {north_m: -63.81, east_m: 132.28, yaw_deg: 39.1}
waypoints:
  - {name: wp5, north_m: -10.11, east_m: 175.97}
"""


@pytest.mark.slow
def test_start_template_from_landmark_make_fixes_the_climb_in_sim(world_dir: Path, tmp_path: Path, capsys):
    out = tmp_path / "mission"
    meta = json.loads((world_dir / "orthophoto.json").read_text())
    ortho_args = [str(world_dir / "orthophoto.png"), "--gsd-m-px", str(meta["gsd_m_px"]), "--origin-px",
                  ",".join(str(v) for v in meta["origin_px"])]
    streets = ["--streets", str(world_dir / "streets.json")]
    # The world's own take-off point is a symmetric avenue crossing: rated, and refused.
    capsys.readouterr()
    assert main(["landmark", "make", *ortho_args, "--waypoints", _csv(tmp_path, "wp1,-43.61,-2.5\n"), *streets,
                 "--start-template", "--out", str(tmp_path / "refused")]) == 0
    said = capsys.readouterr()
    assert "no take-off template" in said.err
    assert load_mission(tmp_path / "refused" / "mission.yaml").start_landmark is None
    # A start at a junction that rates well gets one, and the climb over it is fixed in flight.
    (tmp_path / "base.yaml").write_text(BASE_MISSION)
    assert main(["landmark", "make", *ortho_args, "--mission-in", str(tmp_path / "base.yaml"), *streets,
                 "--start-template", "--out", str(out)]) == 0
    mission = load_mission(out / "mission.yaml")
    lm = mission.start_landmark
    assert lm is not None and lm.template.shape == (140, 140)
    assert lm.template_path == (out / "landmarks" / "start.png").resolve()
    report = tmp_path / "report.json"
    capsys.readouterr()
    assert main(["sim", "--seed", "0", "--mission", str(out / "mission.yaml"), "--report", str(report)]) == 0
    printed = capsys.readouterr().out
    rep = json.loads(report.read_text())
    # The summary says what the report says: the fixes against truth and the error budget.
    f, b = rep["fix_error_m"], rep["attitude_error_budget"]
    assert f"fixes against truth: {f['count']} accepted, error p50 {f['p50']} m" in printed
    assert f"the autopilot's attitude error alone {b['tilt_rms_m']} m rms" in printed
    start = rep["navigation"]["start_landmark"]
    assert start["accepted"] >= 180, start  # measured: 226 of 726, the rest not_in_view
    # outside_search_window: the climb is blind below 20 m and drifts (the fitted EKF does not see
    # the wind's drift while it is fed the start point), so the first frames look too far off.
    assert set(start["rejected"]) <= {"not_in_view", "peak_weak", "peak_not_unique", "outside_search_window"}
    # The climb's worst is before the template's first fix (blind below 20 m, the drift the EKF
    # does not see: 3.17 m here; < 2.0 on the old fake); the fixes themselves, next, are good.
    assert rep["climb"]["max_error_m"] < 3.5
    assert rep["fix_error_m"]["max"] < 1.6  # every fix, the start's included, against truth: measured 1.32 m
    # And the one-waypoint mission after the climb, against truth: measured complete, rms 1.02 m,
    # max 1.30 m, 0.60 m from wp5 at the end.
    assert rep["mission_complete"] is True and rep["max_error_m"] < 1.6
    assert rep["final_true_distance_to_last_waypoint_m"] < 1.0


def _csv(tmp_path: Path, rows: str) -> str:
    p = tmp_path / "wps.csv"
    p.write_text("name,north_m,east_m\n" + rows)
    return str(p)
