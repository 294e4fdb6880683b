"""VO's scale over a built-up city, everything else exact (streetnavd.sim.vo_probe).

Roof, tree and car points back-projected onto the ground plane move faster than the ground, so a
VO that keeps them reads the distance long; VoConfig.above_ground_cut_px drops the points that run
ahead of their ground prediction (nothing is below the ground)."""

from __future__ import annotations

import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vo import VoConfig
from streetnavd.sim.vo_probe import scripted_frames, vo_leg_errors


@pytest.mark.slow
def test_roofs_do_not_lengthen_the_increments(paper):
    camera = CameraModel.default(300, 300)
    frames, points = scripted_frames(paper, camera, seed=0, flat=True, max_legs=3)
    results = {}
    for name, cfg in (("cut", VoConfig()), ("no cut", VoConfig(above_ground_cut_px=0.0))):
        legs = vo_leg_errors(frames, points, camera, cfg)
        assert len(legs) == 3
        dist = sum(e.distance_m for e in legs)
        results[name] = 100.0 * sum(e.along_m for e in legs) / dist
    print(f"\nVO along-track error over the first 3 legs of seed 0 ({dist:.0f} m, exact attitude and height): "
          f"{results['no cut']:+.2f} % without the above-ground cut, {results['cut']:+.2f} % with it")
    assert results["no cut"] > 0.4  # the effect is real: roofs make the increments long
    assert abs(results["cut"]) < 0.5 * results["no cut"]
