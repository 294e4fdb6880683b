"""``sim --plots``: each run is drawn against its own truth (issue 17 item 7).

The VO-only baseline flies another path than the landmark run; its Figure 10 error must be
against where it flew, not where the landmark run flew.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from streetnavd.analysis.plots import Series, position_error, run_errors, waypoints_without_fix


def _runs():
    t = np.linspace(0.0, 60.0, 121)
    truth = Series("truth (streetnavd)", t, 5.0 * t, np.zeros_like(t))  # flies north
    est = Series("streetnavd", t, 5.0 * t + 0.3, np.full_like(t, -0.4))  # 0.5 m off its truth
    # The VO-only run drifts east and believes it flew the mission: its belief sits on the landmark
    # run's path, its truth is off by 0.1 m/s * t east (6 m at the end).
    t_vo = np.linspace(0.0, 61.0, 100)  # another run: other frame times, other length
    vo_truth = Series("truth (VO only)", t_vo, 5.0 * t_vo, 0.1 * t_vo)
    vo = Series("VO only", t_vo, 5.0 * t_vo, np.zeros_like(t_vo))
    return truth, est, vo, vo_truth


def test_the_vo_only_error_is_against_its_own_truth():
    truth, est, vo, vo_truth = _runs()
    errs = run_errors(truth, est, vo, vo_truth)
    assert [e.label for e in errs] == ["streetnavd", "VO only"]
    np.testing.assert_allclose(errs[0].horizontal_m, 0.5, atol=1e-9)
    # Against its own truth the VO-only error grows to 6.1 m ...
    np.testing.assert_allclose(errs[1].horizontal_m, 0.1 * vo.t_s, atol=1e-9)
    np.testing.assert_allclose(errs[1].east_m, -0.1 * vo.t_s, atol=1e-9)
    assert errs[1].horizontal_m.max() == pytest.approx(6.1)
    # ... where against the landmark run's truth (the old figure) it looked almost perfect.
    wrong = position_error(vo, truth)
    assert wrong.horizontal_m[:-2].max() < 1e-6


def test_without_its_own_truth_the_vo_only_run_is_taken_to_have_flown_the_same_path():
    truth, est, vo, _ = _runs()
    errs = run_errors(truth, est, vo)  # e.g. two estimators over one recording
    np.testing.assert_allclose(errs[1].horizontal_m, position_error(vo, truth).horizontal_m)
    assert len(run_errors(truth, est)) == 1


def test_the_waypoints_that_gave_no_fix():
    lm = object()
    wps = [SimpleNamespace(name="wp1", north_m=1.0, east_m=2.0, landmark=lm),
           SimpleNamespace(name="wp2", north_m=3.0, east_m=4.0, landmark=lm),
           SimpleNamespace(name="turn", north_m=5.0, east_m=6.0, landmark=None),  # no landmark: no fix expected
           SimpleNamespace(name="wp3", north_m=7.0, east_m=8.0, landmark=lm)]
    per = {"wp1": 4, "wp2": 0, "turn": 0, "wp3": 0}
    assert waypoints_without_fix(wps, per) == [("wp2", 3.0, 4.0), ("wp3", 7.0, 8.0)]
    assert waypoints_without_fix(wps, {}) == []


def test_the_figures_draw_both_truths_the_fixes_and_the_missed_waypoints(tmp_path):
    pytest.importorskip("matplotlib", reason="the figures need matplotlib (pip install 'streetnavd[plots]')")
    import matplotlib.pyplot as plt

    from streetnavd.analysis import plots

    truth, est, vo, vo_truth = _runs()
    fixes = Series("accepted fixes", np.array([10.0, 30.0]), np.array([50.2, 150.1]), np.array([0.3, -0.2]))
    drawn: dict[str, dict[str, np.ndarray]] = {}
    savefig = plt.Figure.savefig

    def capture(fig, path, *a, **k):  # what each figure plots, by line label
        drawn[str(path).rsplit("/", 1)[-1]] = {ln.get_label(): (np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata()))
                                              for ax in fig.axes for ln in ax.get_lines()}
        return savefig(fig, path, *a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(plt.Figure, "savefig", capture)
    try:
        paths = plots.figures(tmp_path, truth, est, vo, [(0.0, 0.0), (300.0, 0.0)], title="t",
                              vo_truth=vo_truth, fixes=fixes, no_fix_waypoints=[("wp2", 300.0, 0.0)])
    finally:
        mp.undo()
    assert [p.name for p in paths] == ["fig7_x.png", "fig8_y.png", "fig9_path.png", "fig10_error.png"]
    for p in paths:
        assert p.stat().st_size > 5000
    fig9 = drawn["fig9_path.png"]
    # Where each run flew, beside what it believed (x is east, y is north on the path).
    np.testing.assert_allclose(fig9["truth (VO only)"][0], vo_truth.east_m)
    np.testing.assert_allclose(fig9["VO only"][0], vo.east_m)
    np.testing.assert_allclose(fig9["truth (streetnavd)"][1], truth.north_m)
    assert "accepted fixes (2)" in fig9 and "no fix at 1 waypoint(s)" in fig9
    fig10 = drawn["fig10_error.png"]
    vo_err = fig10["VO only: horizontal (against its own truth)"]
    np.testing.assert_allclose(vo_err[1], 0.1 * vo.t_s, atol=1e-9)
    np.testing.assert_allclose(fig10["streetnavd: horizontal"][1], 0.5, atol=1e-9)
    np.testing.assert_allclose(fig10["accepted fixes (2): their error"][1], [np.hypot(0.2, 0.3), np.hypot(0.1, 0.2)])


def test_the_covariance_figure_draws_the_sent_sigma_and_the_nees_the_evaluator_reports(tmp_path):
    """fig11: the true error against +-3 sigma of each covariance; its NEES is the report's."""
    pytest.importorskip("matplotlib", reason="the figures need matplotlib (pip install 'streetnavd[plots]')")
    import matplotlib.pyplot as plt

    from streetnavd.analysis import plots
    from streetnavd.analysis.evaluation import Evaluator, FrameRecord

    rng = np.random.default_rng(3)
    ev = Evaluator(landmark_points_ne=[], thr1_m=10.0)
    for i in range(200):
        truth = (float(i), 0.0)
        err = rng.normal(0.0, [1.0, 0.5])  # an honest navigator: sigma 1 m north, 0.5 m east
        est = (truth[0] + err[0], truth[1] + err[1])
        ev.add(FrameRecord(t_s=0.05 * i, est_ne=est, truth_ne=truth, mode="vo", fix=False, frame_ms=1.0,
                           cov_ne_m2=(1.0, 0.0, 0.25), sent=(est[0], est[1], (16.0, 0.0, 16.0))))
    ev.add(FrameRecord(t_s=-1.0, est_ne=(0.0, 0.0), truth_ne=(0.0, 0.0), mode="vo", fix=False, frame_ms=1.0,
                       climb=True, cov_ne_m2=(1.0, 0.0, 1.0)))  # the climb is not the mission's
    nav = plots.covariance_series(ev.records, sent=False)
    sent = plots.covariance_series(ev.records, sent=True)
    assert len(nav.t_s) == 200 and len(sent.t_s) == 200
    report = ev.consistency()
    assert float(np.mean(nav.nees())) / 2.0 == pytest.approx(report["navigator"]["nees_per_dof"], abs=1e-3)
    assert float(np.mean(sent.nees())) / 2.0 == pytest.approx(report["sent"]["nees_per_dof"], abs=1e-3)
    assert 0.7 < report["navigator"]["nees_per_dof"] < 1.3  # honest by construction
    drawn: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    savefig = plt.Figure.savefig

    def capture(fig, path, *a, **k):
        drawn.update({ln.get_label(): (np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata()))
                      for ax in fig.axes[:1] for ln in ax.get_lines()})
        return savefig(fig, path, *a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(plt.Figure, "savefig", capture)
    try:
        path = plots.covariance_figure(tmp_path, nav, sent, title="t", fix_t_s=np.array([1.0]))
    finally:
        mp.undo()
    assert path.name == "fig11_covariance.png" and path.stat().st_size > 5000
    np.testing.assert_allclose(drawn["sent +-3 sigma (error floor)"][1], 12.0)  # 3 * sqrt(16)
    np.testing.assert_allclose(drawn["true error (estimate - truth)"][1], nav.error_ne_m[:, 0])
