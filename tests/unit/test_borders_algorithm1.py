"""Algorithm 1 (paper section 5.2) step by step on synthetic line sets, and Eq. 3 on synthetic borders."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.borders import (
    NO_LONG_LINES,
    NO_PARALLEL_PAIR,
    Algorithm1Config,
    BorderResult,
    Line,
    algorithm1,
    align_to_template,
    borders_from_segments,
    line_separation_px,
    merge_collinear,
)

PAPER = Algorithm1Config()  # l = 50, retry 25, alpha = tan 3 deg, no extension


def seg(angle_deg: float, offset_px: float, length_px: float, along_px: float = 0.0) -> Line:
    """A segment of the given direction whose foot point is ``offset_px`` along the normal."""
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    n = np.array([-math.sin(a), math.cos(a)])
    p = offset_px * n + along_px * d
    q = p + length_px * d
    return Line.from_points(p[0], p[1], q[0], q[1])


def test_line_normal_form_is_consistent_for_vertical_and_wrapped_lines():
    up = Line.from_points(10.0, 90.0, 10.0, 10.0)  # drawn bottom to top
    down = Line.from_points(20.0, 10.0, 20.0, 90.0)
    assert up.angle_rad == pytest.approx(math.pi / 2)
    assert down.angle_rad == pytest.approx(math.pi / 2)
    assert line_separation_px(up, down) == pytest.approx(10.0)
    # 179.5 deg and 0.5 deg are 1 deg apart, not 179.
    a, b = seg(179.5, 0.0, 80.0), seg(0.5, 30.0, 80.0)
    res = algorithm1([a, b], PAPER)
    assert res.ok


def test_step1_only_lines_of_at_least_l_are_long():
    lines = [seg(0, 0, 80), seg(0, 40, 60), seg(0, 70, 49.9), seg(90, 5, 30)]
    res = algorithm1(lines, PAPER)
    assert res.length_threshold_px == 50.0 and not res.retried
    assert [ln.length_px for ln in res.long_lines] == pytest.approx([80, 60])
    assert res.ok and {round(b.offset_px) for b in res.borders} == {0, 40}


def test_step2_retries_at_25_px_when_no_line_is_50_px_long():
    lines = [seg(10, 0, 40), seg(10, 30, 30), seg(80, 5, 20)]
    res = algorithm1(lines, PAPER)
    assert res.retried and res.length_threshold_px == 25.0
    assert res.ok and {round(b.offset_px) for b in res.borders} == {0, 30}


def test_step2_fails_when_still_no_long_line_after_the_retry():
    res = algorithm1([seg(0, 0, 24.9), seg(0, 20, 10)], PAPER)
    assert not res.ok and res.reason == NO_LONG_LINES and res.retried
    assert algorithm1([], PAPER).reason == NO_LONG_LINES


def test_step3_candidate_sets_follow_the_symmetric_pair_rule():
    # 0, 1 and 2 are parallel (within 3 deg), 3 is not parallel to any of them.
    lines = [seg(0, 0, 100), seg(1, 20, 90), seg(2, 40, 80), seg(45, 0, 70)]
    res = algorithm1(lines, PAPER)
    # Set i holds i and the parallel lines whose own set does not already hold i (footnote 1).
    assert res.candidate_sets == ((0, 1, 2), (1, 2), (2,), (3,))


def test_step3_alpha_is_tan_3_deg():
    near = algorithm1([seg(0, 0, 100), seg(2.9, 30, 100)], PAPER)
    far = algorithm1([seg(0, 0, 100), seg(3.1, 30, 100)], PAPER)
    assert near.ok
    assert not far.ok and far.reason == NO_PARALLEL_PAIR


def test_step4_drops_sets_without_a_partner():
    lines = [seg(0, 0, 100), seg(1, 20, 90), seg(2, 40, 80), seg(45, 0, 70)]
    res = algorithm1(lines, PAPER)
    assert res.kept_sets == ((0, 1, 2), (1, 2))


def test_step5_fails_when_no_line_has_a_parallel_partner():
    res = algorithm1([seg(0, 0, 100), seg(30, 10, 100), seg(60, 20, 100), seg(90, 30, 100)], PAPER)
    assert not res.ok and res.reason == NO_PARALLEL_PAIR
    assert res.kept_sets == ()


def test_step6_keeps_the_two_longest_lines_of_a_set():
    lines = [seg(0, 0, 70), seg(0.5, 25, 120), seg(1.0, 50, 90), seg(1.5, 75, 60)]
    res = algorithm1(lines, PAPER)
    assert res.set_pairs[0] == (1, 2)  # set of line 0 = {0, 1, 2, 3}: longest two are 1 and 2
    assert sorted(round(b.length_px) for b in res.borders) == [90, 120]


def test_step6_breaks_a_length_tie_by_the_smallest_slope_difference():
    # Line 0 is the longest; lines 1 and 2 tie for second place, 2 is more parallel to line 0.
    lines = [seg(0, 0, 120), seg(2.5, 30, 80), seg(0.5, 60, 80)]
    res = algorithm1(lines, PAPER)
    assert res.set_pairs[0] == (0, 2)
    assert {round(b.offset_px) for b in res.borders} == {0, 60}


def test_step7_keeps_the_set_with_the_longest_lines():
    # Two parallel families: the short pair (kerb pieces of a side street) and the long pair.
    short_pair = [seg(90, 0, 60), seg(90, 40, 55)]
    long_pair = [seg(10, 0, 150), seg(10, 50, 140)]
    res = algorithm1(short_pair + long_pair, PAPER)
    assert res.ok
    assert sorted(round(b.length_px) for b in res.borders) == [140, 150]
    assert len(res.set_pairs) >= 2  # both families made it to step 6


def test_extension_retries_at_25_px_when_the_long_lines_have_no_partner():
    # One unbroken kerb (long) and the other kerb broken into 30 px pieces (a side-street mouth).
    lines = [seg(0, 0, 150), seg(0, 48, 30, along_px=0), seg(30, 10, 100)]
    paper = algorithm1(lines, PAPER)
    assert not paper.ok and paper.reason == NO_PARALLEL_PAIR  # the published algorithm stops here
    ext = algorithm1(lines, Algorithm1Config(retry_when_no_pair=True))
    assert ext.ok and ext.retried and ext.length_threshold_px == 25.0


def test_pair_predicate_rejects_a_kerb_with_its_sidewalk_edge():
    # Kerbs at 0 and 50 px; the sidewalk's outer edge at 65 px is the longest line of all.
    lines = [seg(0, 0, 120), seg(0, 50, 100), seg(0, 65, 160)]
    plain = borders_from_segments(lines)
    assert {round(b.offset_px) for b in plain.lines} == {0, 65}  # Algorithm 1 alone: the longest pair
    hinted = borders_from_segments(lines, width_hint_px=50.0)
    assert {round(b.offset_px) for b in hinted.lines} == {0, 50}
    assert hinted.width_px == pytest.approx(50.0)


def test_direction_hint_ignores_the_cross_street():
    cross = [seg(90, 0, 200), seg(90, 60, 200)]  # longer kerbs of the other street
    mine = [seg(5, 0, 120), seg(5, 40, 110)]
    res = borders_from_segments(cross + mine, direction_hint_rad=math.radians(5.0))
    assert res.ok and math.degrees(res.angle_rad) == pytest.approx(5.0, abs=1e-6)
    assert res.width_px == pytest.approx(40.0)


def test_merge_collinear_counts_covered_length_only():
    pieces = [seg(0, 10, 40, along_px=0), seg(0, 10.5, 30, along_px=60), seg(0, 9.6, 20, along_px=30)]
    merged = merge_collinear(pieces)
    assert len(merged) == 1
    # Intervals [0, 40], [30, 50], [60, 90]: covered 50 + 30 = 80 of a 90 px extent.
    assert merged[0].length_px == pytest.approx(80.0, abs=0.5)
    assert merged[0].offset_px == pytest.approx(10.0, abs=0.5)


def _borders(angle_deg: float, off1: float, off2: float) -> BorderResult:
    a, b = seg(angle_deg, off1, 100), seg(angle_deg, off2, 100)
    return BorderResult(True, None, a, b, math.radians(angle_deg) % math.pi, abs(off2 - off1))


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 90.0, 145.0, 180.0, -120.0, -5.0])
def test_eq3_psi_is_the_yaw_and_the_180_deg_ambiguity_follows_the_prediction(yaw_deg):
    # A street at azimuth 20 deg: template angle 20 - 90 = -70 deg; in a frame at yaw y: -70 - y.
    tpl = _borders(-70.0, 0.0, 60.0)
    frame = _borders(-70.0 - yaw_deg, 10.0, 70.0)
    for err_deg in (-8.0, 0.0, 8.0):
        al = align_to_template(frame, tpl, street_width_m=12.0, template_gsd_m_px=0.2,
                               predicted_yaw_rad=math.radians(yaw_deg + err_deg))
        assert al.ok
        assert math.degrees(math.remainder(al.psi_rad - math.radians(yaw_deg), 2 * math.pi)) == pytest.approx(
            0.0, abs=1e-9)
    assert al.width_px == pytest.approx(60.0)
    assert al.scale_m_px == pytest.approx(12.0 / 60.0)  # s_est = l_m / l_p
    assert al.template_scale == pytest.approx(1.0)


def test_best_band_all_widths_at_once_as_one_at_a_time():
    """_best_band (every k at once) chooses what the loop over k does, ties and empty pairs included."""
    from streetnavd.core.borders import _best_band, _best_band_loop

    rng = np.random.default_rng(5)
    for trial in range(400):
        nb = int(rng.integers(20, 600))
        prof = rng.normal(0.0, 1.0, nb) * (rng.random(nb) < rng.random())
        if trial % 3 == 0:
            prof = np.round(prof, 1)  # ties
        k0 = int(rng.integers(1, 15))
        ks = np.arange(k0, k0 + int(rng.integers(1, 12)))
        for polarity in (1, -1, 0):
            assert _best_band(prof, ks, polarity) == _best_band_loop(prof, ks, polarity)
