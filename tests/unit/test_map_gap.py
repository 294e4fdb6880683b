"""The map is not the flight (streetnavd.sim.map_gap): the map survey differs from the flight day
in what changes between captures, and only in that."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from streetnavd.core.raster import crop_north_up
from streetnavd.sim.city import CAR, CURB, ROOF, TREE, WorldConfig, generate_world
from streetnavd.sim.map_gap import GAPS, MapCapture

CFG = WorldConfig(seed=3, half_extent_m=100.0, center_north_m=0.0, center_east_m=0.0)


@pytest.fixture(scope="module")
def worlds():
    flight = generate_world(CFG)
    maps = {gap: generate_world(CFG, MapCapture.for_gap(gap, CFG.seed)) for gap in GAPS if gap != "none"}
    return flight, maps


@pytest.mark.slow
def test_the_flight_day_is_the_same_city_with_or_without_maps(worlds):
    flight, maps = worlds
    again = generate_world(CFG)
    assert np.array_equal(again.ortho_bgr, flight.ortho_bgr)
    for m in maps.values():
        # Same streets (the permanent city), so the same kerbs where nothing stands on them.
        assert [s.name for s in m.streets] == [s.name for s in flight.streets]
        kerb = flight.material == CURB
        assert np.mean(m.material[kerb] == CURB) > 0.9


def test_none_is_no_gap_and_unknown_gaps_are_refused():
    assert MapCapture.for_gap("none", 0) is None
    with pytest.raises(ValueError, match="unknown map gap"):
        MapCapture.for_gap("decades", 0)


@pytest.mark.parametrize("gap", ["weeks", "season", "years"])
@pytest.mark.slow
def test_parked_cars_and_sun_differ(worlds, gap):
    flight, maps = worlds
    m, cap = maps[gap], MapCapture.for_gap(gap, CFG.seed)
    cars = flight.material == CAR
    assert cars.sum() > 2000
    # 40 % or more of the flight day's cars are not where they were on the map.
    assert np.mean(m.material[cars] == CAR) < 0.6
    d_az = abs(math.remainder(m.sun_azimuth_deg - flight.sun_azimuth_deg, 360.0))
    assert 30.0 <= d_az <= 90.0
    assert 10.0 <= abs(m.sun_elevation_deg - flight.sun_elevation_deg) <= 25.0 + 1e-9
    assert 0.8 <= cap.gamma <= 1.25 and 0.25 <= cap.map_gsd_m_px <= 0.30 and 70 <= cap.jpeg_quality <= 80


@pytest.mark.parametrize("gap", ["weeks", "season", "years"])
@pytest.mark.slow
def test_the_map_has_its_own_resolution(worlds, gap):
    flight, maps = worlds
    def fine_energy(img):
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        return float(np.mean(np.abs(cv2.Laplacian(g, cv2.CV_32F))))
    # Made at 0.25-0.3 m/px and resampled to the 0.1 m grid: far less detail at the finest scale.
    assert fine_energy(maps[gap].ortho_bgr) < 0.5 * fine_energy(flight.ortho_bgr)


@pytest.mark.slow
def test_seasons_change_canopies(worlds):
    flight, maps = worlds
    cap = MapCapture.for_gap("season", CFG.seed)
    ratio = np.mean(maps["season"].material == TREE) / np.mean(flight.material == TREE)
    s2 = cap.canopy_scale**2  # canopy area goes with the radius squared (x0.92-1.08 per tree)
    assert 0.75 * s2 < ratio < 1.3 * s2
    assert abs(cap.canopy_scale - 1.0) >= 0.2
    assert maps["weeks"].material[flight.material == TREE].tolist().count(TREE) > 0.95 * (flight.material == TREE).sum()


@pytest.mark.slow
def test_years_change_buildings_and_lean_roofs(worlds):
    flight, maps = worlds
    yrs = maps["years"]
    fl_roofs = flight.material == ROOF
    # Some buildings gone since, some new: roofs where the flight day had none and vice versa.
    gone = np.mean(yrs.material[fl_roofs] != ROOF)
    new_m2 = np.sum((yrs.material == ROOF) & ~fl_roofs) * CFG.gsd_m_px**2
    assert 0.03 < gone < 0.3
    assert new_m2 > 20.0  # a new house or garage or more on this 200 m square
    assert len(yrs.buildings) != len(flight.buildings)
    assert MapCapture.for_gap("years", CFG.seed).survey_alt_m is not None


@pytest.mark.slow
def test_the_same_junction_correlates_less_across_the_gap(worlds):
    flight, maps = worlds
    inter = max(flight.intersections, key=lambda x: -math.hypot(x.north_m, x.east_m))
    def crop(w):
        return crop_north_up(w.ortho_gray, w.raster, inter.north_m, inter.east_m, 100, 0.2).astype(np.float32)
    ref = crop(flight)
    ncc = {g: float(cv2.matchTemplate(crop(m), ref, cv2.TM_CCOEFF_NORMED)[0, 0]) for g, m in maps.items()}
    # A gap, but the same place: well below the same-image 1.0, still clearly related.
    for g, v in ncc.items():
        assert 0.3 < v < 0.95, (g, v)
