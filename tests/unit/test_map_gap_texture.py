"""The map's surfaces are imaged anew (streetnavd.sim.map_gap, MAP_FORMAT_VERSION 2).

Measured on the OrthoLoC pair (tools/calibrate_real.py): a real map scores the true place at a
median 0.40 against flight-day frames. The version-1 map shared the flight day's very texture (grain,
leaf clumps, stains drawn from the same random stream) and kept 40-60 % of the parked cars in season:
true matches scored a median 0.80 (tools/calibrate_gates.py, seed 0). Now the texture is the map's
own draw and a season changes 75-95 % of the cars.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from streetnavd.sim.city import CAR, GRASS, WorldConfig, generate_world
from streetnavd.sim.map_gap import MapCapture

CFG = WorldConfig(seed=3, half_extent_m=100.0, center_north_m=0.0, center_east_m=0.0)


@pytest.fixture(scope="module")
def worlds():
    flight = generate_world(CFG)
    return flight, {gap: generate_world(CFG, MapCapture.for_gap(gap, CFG.seed)) for gap in ("weeks", "season")}


def _band(world) -> np.ndarray:
    """The 0.4-1.2 m band of the grey orthophoto: where texture lives at a 0.2 m/px camera."""
    g = cv2.cvtColor(world.ortho_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return cv2.GaussianBlur(g, (0, 0), 4) - cv2.GaussianBlur(g, (0, 0), 12)


@pytest.mark.parametrize("gap", ["weeks", "season"])
def test_the_lawns_texture_is_the_maps_own(worlds, gap):
    flight, maps = worlds
    m = maps[gap]
    lawn = (flight.material == GRASS) & (m.material == GRASS)
    lawn = cv2.erode(lawn.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0  # away from anything else
    assert lawn.sum() > 100_000
    a, b = _band(flight)[lawn], _band(m)[lawn]
    a, b = a - a.mean(), b - b.mean()
    corr = float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))
    # Measured: 0.29 (weeks), 0.36 (season): what remains is the permanent lawn pattern and the
    # season's tone. With the flight day's own texture (version 1): 0.51 and 0.62.
    assert corr < 0.45, corr


def test_a_season_changes_most_parked_cars(worlds):
    flight, maps = worlds
    kept = float(np.mean(maps["season"].material[flight.material == CAR] == CAR))
    # Measured 0.26 (version 1: 0.40); weeks keeps more (0.33 here, 40-60 % changed).
    assert kept < 0.3, kept
    assert MapCapture.for_gap("season", CFG.seed).cars_changed >= 0.75
