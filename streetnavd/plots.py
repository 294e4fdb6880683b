"""The paper's Figures 7-10 as PNG: x and y against time, the x-y path, the error against time.

Needs matplotlib (``pip install 'streetnavd[plots]'``); drawn with the non-interactive Agg backend.
x is north and y is east, as in the paper's NED plots.
"""

from __future__ import annotations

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


def figures(out_dir: Path, truth: Series, estimate: Series, vo_only: Series | None = None,
            waypoints_ne: list[tuple[float, float]] | None = None, title: str = "") -> list[Path]:
    """Write fig7_x.png, fig8_y.png, fig9_path.png, fig10_error.png; returns their paths."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    series = [s for s in (truth, estimate, vo_only) if s is not None]
    styles = {truth.label: {"color": "k", "lw": 1.5}, estimate.label: {"color": "tab:blue", "lw": 1.2}}
    if vo_only is not None:
        styles[vo_only.label] = {"color": "tab:red", "lw": 1.0, "ls": "--"}
    paths = []
    for name, attr, ylabel in (("fig7_x", "north_m", "x (north), m"), ("fig8_y", "east_m", "y (east), m")):
        fig, ax = plt.subplots(figsize=(8, 4))
        for s in series:
            ax.plot(s.t_s, getattr(s, attr), label=s.label, **styles[s.label])
        ax.set_xlabel("time, s")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend()
        ax.set_title(f"{title} {ylabel.split(',')[0]} against time".strip())
        fig.tight_layout()
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    fig, ax = plt.subplots(figsize=(7, 7))
    for s in series:
        ax.plot(s.east_m, s.north_m, label=s.label, **styles[s.label])
    if waypoints_ne:
        wp = np.array(waypoints_ne)
        ax.plot(wp[:, 1], wp[:, 0], "o", color="tab:orange", label="waypoints")
    ax.set_xlabel("y (east), m")
    ax.set_ylabel("x (north), m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"{title} path".strip())
    fig.tight_layout()
    p = out_dir / "fig9_path.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(8, 4))
    for s in series[1:]:
        tn = np.interp(s.t_s, truth.t_s, truth.north_m)
        te = np.interp(s.t_s, truth.t_s, truth.east_m)
        ex, ey = s.north_m - tn, s.east_m - te
        st = styles[s.label]
        ax.plot(s.t_s, np.hypot(ex, ey), label=f"{s.label}: horizontal", color=st["color"], lw=1.4)
        if s is estimate:
            ax.plot(s.t_s, ex, label=f"{s.label}: x", color="tab:green", lw=0.8)
            ax.plot(s.t_s, ey, label=f"{s.label}: y", color="tab:purple", lw=0.8)
    ax.set_xlabel("time, s")
    ax.set_ylabel("position error, m")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"{title} position error".strip())
    fig.tight_layout()
    p = out_dir / "fig10_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
