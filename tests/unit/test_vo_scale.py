"""VO's scale over a built-up city, everything else exact (streetnavd.sim.vo_probe).

Roof, tree and car points back-projected onto the ground plane move faster than the ground, so a
VO that keeps them reads the distance long; VoConfig.above_ground_cut_px drops the points that run
ahead of their ground prediction (nothing is below the ground). The cut is one-sided inside the
tracking noise (0.3 px against ~0.16 px rms), so on ground with nothing on it it reads a little
short: part of its gain over a city is that bias cancelling what is left of the roofs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vo import VoConfig
from streetnavd.sim.scenarios import build_scenario
from streetnavd.sim.vo_probe import scripted_frames, vo_leg_errors


def _along_pct(scenario, legs: int) -> dict[str, float]:
    camera = CameraModel.default(300, 300)
    frames, points = scripted_frames(scenario, camera, seed=0, flat=True, max_legs=legs)
    out = {}
    for name, cfg in (("cut", VoConfig()), ("no cut", VoConfig(above_ground_cut_px=0.0))):
        errs = vo_leg_errors(frames, points, camera, cfg)
        assert len(errs) == legs
        out[name] = 100.0 * sum(e.along_m for e in errs) / sum(e.distance_m for e in errs)
    return out


@pytest.mark.slow
def test_roofs_do_not_lengthen_the_increments(paper):
    r = _along_pct(paper, legs=3)
    print(f"\nVO along-track error, first 3 legs of seed 0 (exact attitude and height): "
          f"{r['no cut']:+.2f} % without the above-ground cut, {r['cut']:+.2f} % with it")
    assert r["no cut"] > 0.4  # the effect is real: roofs make the increments long (measured +0.78 %)
    assert abs(r["cut"]) < 0.5 * r["no cut"]  # measured -0.19 %


@pytest.mark.slow
def test_the_cut_costs_little_where_nothing_stands_on_the_ground(world0):
    """The same path over the same city with its height map emptied: no roof to cut, so what the
    cut changes is its own bias (a one-sided threshold inside the noise)."""
    flat_world = dataclasses.replace(world0, height_dm=np.zeros_like(world0.height_dm))
    r = _along_pct(build_scenario("paper", 0, world=flat_world), legs=3)
    print(f"\nVO along-track error, nothing above the ground: {r['no cut']:+.2f} % without the cut, "
          f"{r['cut']:+.2f} % with it")
    assert abs(r["no cut"]) < 0.3  # flat and exact: VO reads the distance right
    assert -0.6 < r["cut"] - r["no cut"] < 0.0  # the cut's own bias: short, under 0.6 % (measured -0.4 %)
