"""The paper's Figures 7-10 as PNG: x and y against time, the x-y path, the error against time.

Needs matplotlib (``pip install 'streetnavd[plots]'``); drawn with the non-interactive Agg backend.
x is north and y is east, as in the paper's NED plots.

Each run is drawn against its own truth: the VO-only baseline flies another path than the landmark
run (its guidance follows its own, drifting, belief), so its error is against where *it* flew
(``vo_truth``), and Figure 9 shows both flown paths beside both beliefs. The accepted landmark
fixes (the measurements) are marked on every figure, and the landmark waypoints that gave no fix
on Figure 9.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from streetnavd.errors import InputError


@dataclass
class Series:
    label: str
    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray


@dataclass
class ErrorSeries:
    """One run's position error against its own truth, at the run's own frame times."""

    label: str
    t_s: np.ndarray
    north_m: np.ndarray  # estimate - truth (x)
    east_m: np.ndarray  # estimate - truth (y)

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self.north_m, self.east_m)


def position_error(estimate: Series, truth: Series) -> ErrorSeries:
    """``estimate`` minus ``truth`` (truth interpolated to the estimate's times), north and east."""
    tn = np.interp(estimate.t_s, truth.t_s, truth.north_m)
    te = np.interp(estimate.t_s, truth.t_s, truth.east_m)
    return ErrorSeries(estimate.label, np.asarray(estimate.t_s, dtype=np.float64),
                       np.asarray(estimate.north_m, dtype=np.float64) - tn,
                       np.asarray(estimate.east_m, dtype=np.float64) - te)


def run_errors(truth: Series, estimate: Series, vo_only: Series | None = None,
               vo_truth: Series | None = None) -> list[ErrorSeries]:
    """What Figure 10 draws: each run's error against its own truth.

    ``vo_truth`` is where the VO-only run really flew; without it the VO-only run is taken to have
    flown ``truth`` (only right when it is the same flight seen by another estimator, e.g. a replay).
    """
    out = [position_error(estimate, truth)]
    if vo_only is not None:
        out.append(position_error(vo_only, truth if vo_truth is None else vo_truth))
    return out


def waypoints_without_fix(waypoints: Iterable, fixes_per_landmark: Mapping[str, int]) -> list[tuple[str, float, float]]:
    """(name, north_m, east_m) of the landmark waypoints that gave no accepted fix.

    ``waypoints`` are mission waypoints (``name``, ``north_m``, ``east_m``, ``landmark``);
    ``fixes_per_landmark`` is the report's key of that name. A waypoint without a landmark
    cannot give a fix and is not listed; nor is one the report does not mention.
    """
    return [(w.name, float(w.north_m), float(w.east_m)) for w in waypoints
            if getattr(w, "landmark", None) is not None and w.name in fixes_per_landmark
            and int(fixes_per_landmark[w.name]) == 0]


def require_matplotlib() -> None:
    """Raise the InputError now, before a long flight whose plots could not be drawn."""
    _plt()


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("plots need matplotlib: pip install 'streetnavd[plots]'") from None
    return plt


_TRUTH = {"color": "k", "lw": 1.5}
_EST = {"color": "tab:blue", "lw": 1.2}
_VO_TRUTH = {"color": "tab:red", "lw": 1.3, "alpha": 0.55}
_VO = {"color": "tab:red", "lw": 1.0, "ls": "--"}
_FIX = {"marker": "x", "ls": "none", "color": "tab:green", "ms": 5, "mew": 1.2}


def figures(out_dir: Path, truth: Series, estimate: Series, vo_only: Series | None = None,
            waypoints_ne: list[tuple[float, float]] | None = None, title: str = "", *,
            vo_truth: Series | None = None, fixes: Series | None = None,
            no_fix_waypoints: list[tuple[str, float, float]] | None = None) -> list[Path]:
    """Write fig7_x.png, fig8_y.png, fig9_path.png, fig10_error.png; returns their paths.

    ``truth`` is where the ``estimate``'s run flew, ``vo_truth`` where the ``vo_only`` run flew
    (see :func:`run_errors`); ``fixes`` are the accepted landmark fixes (measured positions at their
    frame times), ``no_fix_waypoints`` the landmark waypoints that gave none
    (:func:`waypoints_without_fix`).
    """
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # (series, style): flown paths beside beliefs, each run in its own colour.
    lines: list[tuple[Series, dict]] = [(truth, _TRUTH), (estimate, _EST)]
    if vo_only is not None:
        if vo_truth is not None:
            lines.append((vo_truth, _VO_TRUTH))
        lines.append((vo_only, _VO))
    have_fixes = fixes is not None and len(fixes.t_s) > 0
    fix_label = f"accepted fixes ({len(fixes.t_s)})" if have_fixes else ""
    paths = []
    for name, attr, ylabel in (("fig7_x", "north_m", "x (north), m"), ("fig8_y", "east_m", "y (east), m")):
        fig, ax = plt.subplots(figsize=(8, 4))
        for s, st in lines:
            ax.plot(s.t_s, getattr(s, attr), label=s.label, **st)
        if have_fixes:
            ax.plot(fixes.t_s, getattr(fixes, attr), label=fix_label, **_FIX)
        ax.set_xlabel("time, s")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
        ax.set_title(f"{title} {ylabel.split(',')[0]} against time".strip())
        fig.tight_layout()
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    fig, ax = plt.subplots(figsize=(7, 7))
    for s, st in lines:
        ax.plot(s.east_m, s.north_m, label=s.label, **st)
    if waypoints_ne:
        wp = np.array(waypoints_ne)
        ax.plot(wp[:, 1], wp[:, 0], "o", color="tab:orange", label="waypoints")
    if have_fixes:
        ax.plot(fixes.east_m, fixes.north_m, label=fix_label, **_FIX)
    if no_fix_waypoints:
        miss = np.array([(n, e) for _, n, e in no_fix_waypoints])
        ax.plot(miss[:, 1], miss[:, 0], "X", color="tab:red", ms=12, ls="none",
                label=f"no fix at {len(no_fix_waypoints)} waypoint(s)")
        for name, n, e in no_fix_waypoints:
            ax.annotate(f"{name}: no fix", (e, n), xytext=(6, 6), textcoords="offset points", color="tab:red",
                        fontsize="small")
    ax.set_xlabel("y (east), m")
    ax.set_ylabel("x (north), m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(f"{title} path: flown (truth) and believed".strip())
    fig.tight_layout()
    p = out_dir / "fig9_path.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(8, 4))
    errors = run_errors(truth, estimate, vo_only, vo_truth)
    for err, st in zip(errors, (_EST, _VO), strict=False):
        own = " (against its own truth)" if err is not errors[0] and vo_truth is not None else ""
        ax.plot(err.t_s, err.horizontal_m, label=f"{err.label}: horizontal{own}", color=st["color"], lw=1.4)
    ax.plot(errors[0].t_s, errors[0].north_m, label=f"{errors[0].label}: x", color="tab:green", lw=0.8)
    ax.plot(errors[0].t_s, errors[0].east_m, label=f"{errors[0].label}: y", color="tab:purple", lw=0.8)
    if have_fixes:
        fe = position_error(fixes, truth)
        ax.plot(fe.t_s, fe.horizontal_m, label=f"{fix_label}: their error", **{**_FIX, "color": "k", "ms": 4})
    ax.set_xlabel("time, s")
    ax.set_ylabel("position error, m")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(f"{title} position error".strip())
    fig.tight_layout()
    p = out_dir / "fig10_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


@dataclass
class CovarianceSeries:
    """The horizontal error of one run against the covariance that came with it, per frame."""

    t_s: np.ndarray
    error_ne_m: np.ndarray  # (n, 2): estimate - truth
    cov_m2: np.ndarray  # (n, 3): (nn, ne, ee)
    label: str

    def sigma_ne_m(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.cov_m2[:, [0, 2]], 0.0))

    def nees(self) -> np.ndarray:
        """e^T P^-1 e per frame (2 degrees of freedom)."""
        pnn, pne, pee = self.cov_m2.T
        det = pnn * pee - pne**2
        en, ee = self.error_ne_m.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return (pee * en**2 - 2.0 * pne * en * ee + pnn * ee**2) / det


def covariance_series(records: Iterable, *, sent: bool) -> CovarianceSeries | None:
    """The mission's frames (climb excluded) with the navigator's covariance (``sent`` False) or
    the one sent to the autopilot in VISION_POSITION_ESTIMATE (error floor applied), or None."""
    rows = []
    for r in records:
        if r.climb or r.truth_ne is None:
            continue
        if sent and r.sent is not None:
            rows.append((r.t_s, r.sent[0] - r.truth_ne[0], r.sent[1] - r.truth_ne[1], *r.sent[2]))
        elif not sent and r.cov_ne_m2 is not None:
            rows.append((r.t_s, r.est_ne[0] - r.truth_ne[0], r.est_ne[1] - r.truth_ne[1], *r.cov_ne_m2))
    if not rows:
        return None
    a = np.array(rows, dtype=np.float64)
    label = "sent to the autopilot" if sent else "navigator"
    return CovarianceSeries(a[:, 0], a[:, 1:3], a[:, 3:6], label)


def covariance_figure(out_dir: Path, navigator: CovarianceSeries, sent: CovarianceSeries | None = None,
                      title: str = "", fix_t_s: np.ndarray | None = None) -> Path:
    """fig11_covariance.png: each axis's true error against +-3 sigma of the navigator's covariance
    and of the one sent to the autopilot, and the NEES per degree of freedom over time (1 is
    honest; the 99 % line is where an honest filter leaves 1 % of frames above)."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes[:2], ("x (north)", "y (east)"), strict=True)):
        ax.plot(navigator.t_s, navigator.error_ne_m[:, k], color="k", lw=1.0, label="true error (estimate - truth)")
        s = 3.0 * navigator.sigma_ne_m()[:, k]
        ax.fill_between(navigator.t_s, -s, s, color="tab:blue", alpha=0.25, lw=0, label="navigator +-3 sigma")
        if sent is not None:
            ss = 3.0 * sent.sigma_ne_m()[:, k]
            ax.plot(sent.t_s, ss, color="tab:red", lw=0.8, label="sent +-3 sigma (error floor)")
            ax.plot(sent.t_s, -ss, color="tab:red", lw=0.8)
        if fix_t_s is not None and len(fix_t_s):
            ax.plot(fix_t_s, np.zeros_like(fix_t_s), "|", color="tab:green", ms=6, label="accepted fix")
        ax.set_ylabel(f"{axis} error, m")
        ax.grid(True, alpha=0.3)
        tops = [float(np.abs(navigator.error_ne_m[:, k]).max()), float(np.percentile(s, 95))]
        if sent is not None and len(sent.t_s):  # the sent band in view too: it is the one the EKF uses
            tops.append(float(np.percentile(3.0 * sent.sigma_ne_m()[:, k], 95)))
        lim = 1.15 * max(tops)
        ax.set_ylim(-lim, lim)
    axes[0].legend(fontsize="small", ncol=2, loc="upper left")
    ax = axes[2]
    for series, color in ((navigator, "tab:blue"), (sent, "tab:red")):
        if series is None:
            continue
        n = series.nees() / 2.0
        ax.semilogy(series.t_s, np.clip(n, 1e-4, None), color=color, lw=0.8,
                    label=f"{series.label}: NEES/dof mean {float(np.nanmean(n)):.2f}, "
                          f"{100.0 * float(np.mean(n * 2.0 > -2.0 * np.log(0.01))):.1f} % outside 99 %")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="honest (1)")
    ax.axhline(-np.log(0.01), color="gray", lw=0.8, ls=":", label="99 % ellipse")
    ax.set_ylabel("NEES per dof")
    ax.set_xlabel("time, s")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize="small")
    axes[0].set_title(f"{title} covariance against the true error".strip())
    fig.tight_layout()
    p = out_dir / "fig11_covariance.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
