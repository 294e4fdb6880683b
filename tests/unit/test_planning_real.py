"""``landmark make`` on a real map: the OrthoLoC map tile (issue 17 item 5).

The data (CC BY-NC-SA 4.0, not in the repository) is read from ``../shared/data/real/ortholoc-urban-residential/``
beside the repository; the tests skip when it is not there. ``urban_residential_xDOP.tif`` is the
map (the official survey orthophoto: summer, hard sun shadows; README there), ``urban_residential_DOP.tif``
the flight day's orthophoto of the same ground: 1024 px at 0.1815 m/px, a local metric frame tagged EPSG:4326.

Places (NED metres of the tiles' frame, found by looking at the map tile): a main road runs east-west
across the north half (image angle about 173 deg, centre line N = 12.25 + 0.11 E), a side street
leaves it to the south at E 45.8: a T-junction, the building on its east corner throwing a hard
shadow over half of the mouth on the map. The main road's kerb lines are 12.4 m apart there and
mid-block (the north granite gutter to the south kerb beyond the parking lane; the kerb-line pair
search finds that pair at both). The landmark waypoint is in the mouth, 3.3 m south of the main
road's centre line: a 20 m template centred on the centre line of a 12.5 m road sees only 3.75 m
of the side street, and there most of what crosses the main road on the map is the shadow's edge
(the same place rates 0.04 on the flight-day tile). The other T-junction, where a street comes in
from the north at E -84, is 9 m from the tiles' west edge: no room for the search area around it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from streetnavd.planning.scoring import GOOD_SCORE, score_point

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "ortholoc-urban-residential"
MAP = DATA / "urban_residential_xDOP.tif"
FLIGHT_DAY = DATA / "urban_residential_DOP.tif"

#: The T-junction on the main road: in the side street's mouth, 3.3 m south of the main road's centre line.
JUNCTION = (14.0, 45.8)
#: Mid-block stretches of the main road: on its centre line, and 3.3 m south of it as at the junction.
MID_BLOCK = [(12.25 + 0.11 * e + dn, e) for dn in (0.0, -3.3) for e in (-40.0, -20.0, -7.0, 0.0, 20.0)]
#: Kerb line to kerb line (what a street map or a tape measure would say): see the module docstring.
MAIN_ROAD_WIDTH_M = 12.5


def _load(path: Path):
    if not path.is_file():
        pytest.skip(f"real orthophoto not found at {path} (OrthoLoC demo data, see issue 17)")
    pytest.importorskip("rasterio", reason="reading GeoTIFFs needs rasterio (the geo extra)")
    from streetnavd.planning.orthophoto import load_orthophoto

    return load_orthophoto(path)


@pytest.fixture(scope="module")
def real_map():
    return _load(MAP)


def test_the_tiles_local_metric_frame_is_read_as_one(real_map):
    # The CRS tag says EPSG:4326, the transform is in metres: read as a local frame, its 0,0 = NED 0,0.
    r = real_map.raster
    assert r.gsd_m_px == pytest.approx(0.18152, abs=1e-4)
    assert (r.width_px, r.height_px) == (1024, 1024)
    assert r.north_extent_m == pytest.approx((-93.0, 92.9), abs=0.2)
    assert r.east_extent_m == pytest.approx((-92.9, 93.0), abs=0.2)
    assert any("local metric frame" in n for n in real_map.notes)


def _rate(ortho) -> tuple:
    g, r = ortho.gray, ortho.raster
    return (score_point(g, r, *JUNCTION, MAIN_ROAD_WIDTH_M),
            [score_point(g, r, n, e, MAIN_ROAD_WIDTH_M) for n, e in MID_BLOCK])


@pytest.mark.slow
def test_a_t_junction_rates_well_and_mid_block_stretches_poorly(real_map):
    junction, mids = _rate(real_map)
    # Measured: junction 1.00 (kerbs found in all nine placements, the shorter 11.9 m; 14.8 m of kerb
    # line across the main road in the template, 9.3 m of it the side street's kerbs and the rest the
    # shadow's edge); mid-block 0.00 at nine of the ten points, 0.31 at E 20 on the centre line.
    assert junction.total >= 0.9, junction.describe()
    assert junction.components["borders"] >= 0.9 and junction.kerb_length_m >= 8.0
    assert junction.cross_m >= 10.0
    assert junction.street_width_m == MAIN_ROAD_WIDTH_M and junction.width_source == "csv"
    for s in mids:
        assert s.total <= 0.35, (s.north_m, s.east_m, s.describe())
        # The kerbs are there (Eq. 3 would have them); what is missing is anything across the street.
        assert s.components["borders"] >= 0.5, (s.north_m, s.east_m, s.describe())
        assert s.cross_m < 3.0
    assert sorted(s.total for s in mids)[len(mids) // 2] <= 0.05
    assert junction.total - max(s.total for s in mids) >= 0.6


@pytest.mark.slow
def test_the_same_places_rate_the_same_on_the_flight_days_orthophoto():
    # Another capture (autumn, diffuse light, other cars): the rating does not rest on the map's shadows.
    junction, mids = _rate(_load(FLIGHT_DAY))
    # Measured: junction 1.00 (8.5 m across the street), mid-block 0.00 to 0.19 (median 0.00).
    assert junction.total >= 0.9, junction.describe()
    assert max(s.total for s in mids) <= 0.35
    assert sorted(s.total for s in mids)[len(mids) // 2] <= 0.05


def test_landmark_make_on_the_real_tile(tmp_path: Path, real_map, capsys):
    from streetnavd.cli import main
    from streetnavd.mission import load_mission

    rows = [f"junction,{JUNCTION[0]},{JUNCTION[1]},{MAIN_ROAD_WIDTH_M}"]
    rows += [f"mid{k},{n},{e},{MAIN_ROAD_WIDTH_M}" for k, (n, e) in enumerate(MID_BLOCK[:2], start=1)]
    (tmp_path / "wps.csv").write_text("name,north_m,east_m,street_width_m\n" + "\n".join(rows) + "\n")
    status = main(["landmark", "make", str(MAP), "--waypoints", str(tmp_path / "wps.csv"), "--out",
                   str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert status == 1  # the mid-block points are flown on VO alone
    mission = load_mission(tmp_path / "out" / "mission.yaml")
    lm = {w.name: w.landmark for w in mission.waypoints}
    assert lm["junction"] is not None and lm["junction"].street_width_m == MAIN_ROAD_WIDTH_M
    assert lm["mid1"] is None and lm["mid2"] is None
    assert "local metric frame" in err
    assert "fix not pinned along the street" in err
    assert "street width unknown" not in out + err


def test_without_a_width_the_junction_asks_for_one(real_map):
    # The cross-profile width measurement (a darker carriageway between two steps) does not hold on this
    # map (light asphalt, light pavements, granite gutters): the width is not confident, so no landmark.
    s = score_point(real_map.gray, real_map.raster, *JUNCTION)
    assert s.total < GOOD_SCORE
    assert s.width_source == "measured" and not s.width_confident
