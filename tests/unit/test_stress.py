"""Wrong-match defence: a small stress campaign (the full one: tools/stress_landmarks.py)."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.sim.stress import CATEGORIES, StressCampaign, occluded


@pytest.mark.slow
def test_no_wrong_fix_in_a_stress_campaign(paper):
    rep = StressCampaign(paper).run(8, seed=5)
    print("\n" + "\n".join(rep.lines()))
    assert set(rep.categories) == set(CATEGORIES)
    assert all(c.trials == 8 for c in rep.categories.values())
    assert rep.wrong == 0
    # The control group is accepted, and accurately (a campaign where nothing is accepted proves nothing).
    true = rep.categories["true"]
    assert true.accepted >= 4 and true.max_accepted_error_m < 0.5
    for name in ("look_alike", "away"):
        assert rep.categories[name].accepted == 0, name


def test_occlusion_changes_the_frame_where_it_draws():
    rng = np.random.default_rng(1)
    img = np.full((300, 300), 128, np.uint8)
    out = occluded(img, rng, 0.2)
    changed = out != img
    assert 0.02 < changed.mean() < 0.4  # cars, a bus and a canopy: a few percent up to a third of the frame
