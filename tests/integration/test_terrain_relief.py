"""A city on hills (issue 19 item 2): streets up to 20 m above or below the take-off ground, which
the barometer does not see. The navigator measures the height above the ground from the image
scale (landmark fixes, mapped streets' kerbs) and flies the mission on it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from streetnavd.sim.closed_loop import SimOptions, _mission_box, run_simulation
from streetnavd.sim.terrain import relief_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def hills(paper):
    return run_simulation(paper, SimOptions(seed=0, terrain_relief_m=20.0))


def test_the_route_crosses_real_relief(paper):
    """The ground under seed 0's route spans more than 15 m, its largest height 20 m."""
    m = paper.mission
    t = relief_for(0, (m.start_north_m, m.start_east_m), 20.0, _mission_box(m))
    pts = np.array([(m.start_north_m, m.start_east_m)] + [(w.north_m, w.east_m) for w in m.waypoints])
    route = np.concatenate([a + np.linspace(0, 1, 40)[:, None] * (b - a) for a, b in itertools.pairwise(pts)])
    h = t.height_m(route[:, 0], route[:, 1])
    assert float(h.max() - h.min()) > 15.0


def test_the_mission_is_flown_on_the_height_measured_from_the_scale(hills):
    """Measured (seed 0, map gap season, relief 20 m): rms 1.09 m, max 2.33 m; the accepted fixes'
    heights against the true height above their landmark rms 1.22 m (mean +1.15 m), of which 0.96 m
    is the camera's focal-length error (seed 0 draws +0.96 %, twice the lens model's 0.5 % std):
    every image scale shares it, no scale measurement can see it, and it cancels in position
    (metres per pixel = h_scale / f_assumed = l_m / l_p). What is left once it is out: 0.45 m rms.
    The navigator's height above the ground under the nadir rms 1.6 m; the baro alone is up to
    17 m off."""
    rep = hills.report
    assert rep["mission_complete"] is True
    assert rep["terrain"] == "hills" and rep["terrain_relief_m"] == pytest.approx(20.0, abs=0.01)
    recs = [r for r in hills.evaluator.records if not r.climb]
    true = np.array([r.agl_true_m for r in recs])
    est = np.array([r.agl_est_m for r in recs])
    assert float(np.ptp(true)) > 10.0  # the vehicle holds its baro height: the ground moves under it
    err = est - true
    assert float(np.sqrt(np.mean(err**2))) < 2.0
    fixes = np.array([(r.fix_agl_m, r.fix_agl_true_m) for r in hills.evaluator.records if r.fix_agl_m is not None])
    assert len(fixes) > 100
    fix_err = fixes[:, 0] - fixes[:, 1]
    focal = rep["height_above_ground"]["fixes"]["focal_length_share_mean_m"]
    assert 0.8 < focal < 1.1  # the lens seed 0 draws: the bound below is only meaningful with it
    assert float(np.sqrt(np.mean(fix_err**2))) < 1.3
    assert float(np.sqrt(np.mean((fix_err - focal) ** 2))) < 0.6  # what is left once the calibration is out
    assert rep["rms_error_m"] < 1.5 and rep["max_error_m"] < 3.0
