"""Landmark scores on synthetic orthophotos with known streets, and widths measured on the simulated city."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.raster import crop_north_up
from streetnavd.planning.scoring import GOOD_SCORE, ScoreConfig, score_point
from streetnavd.planning.search import suggest_nearby
from streetnavd.planning.street_width import measure_width
from tests.unit.planning_scenes import street_scene

# street_scene(): streets through (0, 0) at azimuth 10 deg (12 m wide) and 100 deg (9 m wide).
AZ_A, WIDTH_A, AZ_B, WIDTH_B = 10.0, 12.0, 100.0, 9.0


@pytest.fixture(scope="module")
def scene():
    return street_scene(seed=0)


def _along(az_deg: float, dist_m: float) -> tuple[float, float]:
    return dist_m * math.cos(math.radians(az_deg)), dist_m * math.sin(math.radians(az_deg))


def _dist_to_line_m(n: float, e: float, az_deg: float) -> float:
    a = math.radians(az_deg)
    return abs(-n * math.sin(a) + e * math.cos(a))


def test_clean_intersection_scores_well_with_a_measured_width(scene):
    img, raster = scene
    s = score_point(img, raster, 0.0, 0.0)
    assert s.total >= GOOD_SCORE, s.describe()
    assert s.model is not None and s.width_source == "measured"
    # The landmark street is one of the two, and its width is the one measured.
    truth = WIDTH_A if min(abs(math.degrees(s.street_angle_rad) - (AZ_A - 90) % 180), 180 -
                           abs(math.degrees(s.street_angle_rad) - (AZ_A - 90) % 180)) < 5 else WIDTH_B
    assert s.street_width_m == pytest.approx(truth, rel=0.05)
    assert s.width_confident
    assert s.kerb_length_m > 10.0  # straight synthetic kerbs, unbroken across the border search area


def test_mid_block_street_scores_badly_for_its_ridge(scene):
    img, raster = scene
    n, e = _along(AZ_A, 30.0)  # on street A's centre line, 30 m from the junction (template: 10 m each side)
    s = score_point(img, raster, n, e)
    assert s.total < GOOD_SCORE
    assert s.components["localised"] < GOOD_SCORE  # it correlates with itself shifted along the kerbs
    assert s.ring_ncc > 0.9


def test_plain_roof_scores_badly_for_lack_of_kerbs(scene):
    img, raster = scene
    n, e = 25.0, -25.0
    assert min(_dist_to_line_m(n, e, AZ_A), _dist_to_line_m(n, e, AZ_B)) > 10 + WIDTH_A / 2 + 3  # no street in it
    s = score_point(img, raster, n, e)
    assert s.total < GOOD_SCORE
    # The roof rows' straight boundaries pass for a 5 m kerb pair in one or two of the nine placements
    # (measured 0.20): far from a street's kerbs, found in all of them.
    assert s.components["borders"] < 0.25


def test_known_width_wins_and_a_disagreement_is_reported(scene):
    img, raster = scene
    ok = score_point(img, raster, 0.0, 0.0, known_width_m=WIDTH_B)
    assert ok.street_width_m == WIDTH_B and ok.width_source == "csv"
    assert not any("check it" in n for n in ok.notes)
    close = score_point(img, raster, 0.0, 0.0, known_width_m=WIDTH_A * 1.1)  # 10 % off street A: fine
    assert not any("check it" in n for n in close.notes), close.notes
    off = score_point(img, raster, 0.0, 0.0, known_width_m=WIDTH_A * 1.3)  # neither street is that wide
    assert any("check it" in n and f"{WIDTH_A * 1.3:g} m" in n for n in off.notes), off.notes


def test_a_known_width_that_disagrees_with_the_measured_one_is_kept_with_a_warning():
    # One straight 9 m street. Before issue 17 a known 20 m (no kerb pair that far apart in the
    # template) was dropped ("street width unknown"); it must win all the same.
    img, raster = street_scene(seed=2, streets=(((0.0, 0.0), AZ_A, WIDTH_B),))
    measured = score_point(img, raster, 0.0, 0.0)
    assert measured.street_width_m == pytest.approx(WIDTH_B, rel=0.05) and measured.width_source == "measured"
    for known in (12.0, 20.0):
        s = score_point(img, raster, 0.0, 0.0, known_width_m=known, width_source="csv")
        assert s.street_width_m == known and s.width_source == "csv", s.describe()
        assert "street width unknown" not in s.describe()
        assert any(f"known street width {known:g} m but measured 9.0 m" in n and "the known width is used" in n
                   for n in s.notes), s.notes
    # Wider than the template: no kerb model at all, and still the known width.
    s = score_point(img, raster, 0.0, 0.0, known_width_m=24.0, width_source="mission")
    assert s.street_width_m == 24.0 and s.width_source == "mission"
    assert s.model is None and s.components["borders"] == 0.0
    assert any("no kerb pair 24 m apart at the point" in n for n in s.notes), s.notes


def test_a_look_alike_nearby_lowers_the_score(scene):
    img, raster = scene
    cfg = ScoreConfig(search_radius_m=24.0)
    before = score_point(img, raster, 0.0, 0.0, config=cfg)
    # Paste a copy of the junction 22 m east: outside the template (10 m half side), inside the search area.
    copy = img.copy()
    patch = crop_north_up(img, raster, 0.0, 0.0, 221, raster.gsd_m_px)
    c, r = (round(float(v)) for v in raster.to_pixel(0.0, 22.0))
    copy[r - 110: r + 111, c - 110: c + 111] = patch
    after = score_point(copy, raster, 0.0, 0.0, config=cfg)
    assert before.second_peak_ratio < 0.8
    assert after.second_peak_ratio > 0.95
    assert after.components["unique"] == 0.0
    assert after.total < GOOD_SCORE <= before.total


@pytest.mark.slow
def test_suggest_finds_the_intersection_near_a_bad_point(scene):
    img, raster = scene
    n, e = 12.0, -12.0  # on a roof corner, 17 m from the junction
    requested = score_point(img, raster, n, e)
    assert requested.total < GOOD_SCORE
    found = suggest_nearby(img, raster, n, e)
    assert found, "no suggestion"
    best = found[0]
    assert best.total >= GOOD_SCORE > requested.total
    assert math.hypot(best.north_m, best.east_m) <= 4.0  # at the junction (0, 0), within one grid step
    assert all(s.good for s in found)


def test_widths_measured_on_the_simulated_city_match_its_streets(world0):
    """Street widths measured across junction streets of the seed-0 city against the street metadata."""
    gray, raster = world0.gray_level(1), world0.raster_level(1)
    errors, total = [], 0
    for inter in world0.intersections:
        if inter.angle_deg < 60 or not world0.raster.contains(inter.north_m, inter.east_m, margin_m=40.0):
            continue
        patch = crop_north_up(gray, raster, inter.north_m, inter.east_m, 300, 0.2)
        for name in inter.streets:
            street = world0.street(name)
            m = measure_width(patch, 0.2, (street.azimuth_rad - math.pi / 2) % math.pi)
            total += 1
            if m.confident:
                errors.append(m.width_m / street.width_m - 1.0)
        if total >= 120:
            break
    err = np.abs(errors)
    assert len(err) >= 0.4 * total, (len(err), total)
    assert float(np.median(err)) < 0.02
    assert float(np.mean(err < 0.05)) >= 0.85


def test_junction_map_peaks_at_the_crossing(scene):
    from streetnavd.planning.junction_map import junction_map, junction_peaks

    img, raster = scene
    g = 0.4
    patch = crop_north_up(img, raster, 0.0, 0.0, 300, g)  # 120 m around the junction (edges: mirrored streets)
    col, row, _v = junction_peaks(junction_map(patch, g), g, limit=1)[0]
    n, e = -(row - 149.5) * g, (col - 149.5) * g
    assert math.hypot(n, e) < 2.0, (n, e)


@pytest.mark.slow
def test_auto_from_imagery_picks_the_junction_on_the_route(scene):
    from streetnavd.planning.search import pick_along_path

    img, raster = scene
    start, end = _along(AZ_A, -35.0), _along(AZ_A, 35.0)  # along street A, across street B at (0, 0)
    picked, _n = pick_along_path(img, raster, [start, end], corridor_m=10.0, spacing_m=20.0, count=2)
    assert picked, "nothing picked"
    best = max(picked, key=lambda s: s.total)
    assert math.hypot(best.north_m, best.east_m) < 2.0
    assert best.good
