#!/usr/bin/env python3
"""Compare the fake autopilot's airframe + flight control with real ArduCopter SITL on its sysid flights.

    .venv/bin/python tools/fit_dynamics.py [--data ../shared/data/sitl/sysid] [--flights F2 F1]
        [--dynamics arducopter|ideal] [--plot docs/images/dynamics-fit.png] [--json out.json]
        [--reference tests/data/sitl_step_metrics.json] [--set FIELD=VALUE ...]

For each flight (default F2 = ``extnav_truth/``, F1 = ``gps_steps/``; RESULTS.md there) it reads the
GUIDED setpoints SITL was sent (sent.jsonl) and SITL's truth (SIM_STATE in obs.jsonl.gz), replays the same
setpoints at the same times through :class:`~streetnavd.sim.autopilot_control.FlightControl` +
:class:`~streetnavd.sim.vehicle.Vehicle` (no sockets, 200 Hz, belief = truth, no wind, no vibration:
SITL has neither), computes the step metrics of RESULTS.md on both (``streetnavd.sim.step_response``) and
prints them side by side with the relative difference and the acceptance of GitHub issue 16 (item 2).

``--plot`` draws, per velocity step, SITL's truth velocity along the step axis against the fake's,
the heading during the turns into the travel direction and the commanded yaw steps, the lean on the
5 -> 10 m/s step and the speed after the setpoints stop. ``--json`` writes both sides' metrics and the
checks; ``--reference`` writes SITL's metrics alone (derived numbers, with the source flights) and each
flight's sequence as segments + setpoint period: the file ``tests/unit/test_dynamics_fit.py`` checks
the fake against when the shared data are not there. ``--set`` overrides a VehicleConfig field (to try
a fit). Exit status 1 when
an accepted metric is out of tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from streetnavd.sim.step_response import (
    ACCEPTANCE,
    Check,
    Sequence,
    Trace,
    compare,
    load_sitl_flight,
    replay,
    sequence_metrics,
    sequence_to_dict,
)
from streetnavd.sim.vehicle import VehicleConfig

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared/data/sitl/sysid"
FLIGHTS = {"F1": "gps_steps", "F2": "extnav_truth", "F3": "extnav_truth_delayed", "F4": "odometry_velocity"}
SOURCE = ("ArduCopter V4.7.0-dev (90700977) SITL, --model +, scripted GUIDED sequence "
          "(shared/data/sitl/sysid, RESULTS.md)")


def vehicle_config(dynamics: str, overrides: list[str]) -> VehicleConfig:
    """The replayed airframe: the default one without vibration, with ``FIELD=VALUE`` overrides."""
    kinds = {f.name: f.type for f in fields(VehicleConfig)}
    values: dict[str, object] = {"dynamics": dynamics, "vibration_peak_rad": 0.0}
    for item in overrides:
        name, _, text = item.partition("=")
        if name not in kinds:
            raise SystemExit(f"--set: VehicleConfig has no field {name!r}")
        values[name] = text if name == "dynamics" else float(text)
    return VehicleConfig(**values)


def format_table(checks_by_flight: dict[str, list[Check]]) -> str:
    """One row per metric: per flight SITL, fake, relative difference; then the tolerance and verdict."""
    flights = list(checks_by_flight)
    head = ["group", "segment", "metric"]
    for f in flights:
        head += [f"SITL {f}", f"fake {f}", "diff"]
    head += ["tolerance", "ok"]
    rows = [head]
    first = checks_by_flight[flights[0]]
    for i, c in enumerate(first):
        row = [c.group, c.segment, c.metric]
        ok = True
        for f in flights:
            cf = checks_by_flight[f][i]
            row += [_num(cf.sitl), _num(cf.fake), _diff(cf)]
            ok = ok and cf.ok
        row += [_tol(c), ("yes" if ok else "NO") if c.accepted else "(info)"]
        rows.append(row)
    widths = [max(len(r[j]) for r in rows) for j in range(len(head))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows)


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def _diff(c: Check) -> str:
    if c.sitl is None or c.fake is None:
        return "-"
    if c.metric == "overshoot_pct":
        return f"{c.fake - c.sitl:+.1f}pp"
    if c.metric == "max_tilt_deg":
        return f"{c.fake - c.sitl:+.1f}deg"
    r = c.rel_diff
    return "-" if r is None else f"{100 * r:+.0f}%"


def _tol(c: Check) -> str:
    t = c.tolerance
    if t is None:
        return "-"
    parts = []
    if t.rel is not None:
        parts.append(f"{100 * t.rel:.0f}%")
    if t.abs is not None:
        parts.append(f"{t.abs:g}{'pp' if c.metric == 'overshoot_pct' else ' deg' if 'deg' in c.metric else ''}")
    return " or ".join(parts)


def plot(path: Path, sequence: Sequence, sitl: dict[str, Trace], fake: Trace, label: str) -> None:
    """Velocity per step and heading per turn: SITL's truth (each flight) against the fake's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [s for s in sequence.segments if s.type_mask == 3527 and s.name != "hold0"]
    turns = [s for s in sequence.segments if s.name in ("vx+5", "vy+5", "vx-10", "vx+5_pre_silence")]
    yaws = [s for s in sequence.segments if s.type_mask == 2503]
    tilt = [s for s in sequence.segments if s.name == "vx+10"]
    silence = [s for s in sequence.segments if s.type_mask is None]
    panels = ([("v", s) for s in steps] + [("yaw", s) for s in turns + yaws] + [("tilt", s) for s in tilt]
              + [("speed", s) for s in silence])
    ncol = 4
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.9 * nrow), squeeze=False)
    for ax, (kind, seg) in zip(axes.flat, panels, strict=False):
        for name, trace in [*sitl.items(), (label, fake)]:
            t = trace.t_s - seg.t_s
            w = (t >= -1.0) & (t <= seg.duration_s)
            style = {"lw": 2.2, "color": "C3"} if trace is fake else {"lw": 1.2}
            if kind == "v":
                axis = _step_axis(sequence, seg)
                v = trace.vn_m_s if axis == 0 else trace.ve_m_s
                ax.plot(t[w], v[w], label=name, **style)
            elif kind == "tilt":
                lean = np.degrees(np.arccos(np.cos(trace.roll_rad[w]) * np.cos(trace.pitch_rad[w])))
                ax.plot(t[w], lean, label=name, **style)
            elif kind == "speed":
                t_last = sequence.setpoints[-1].t_s - seg.t_s
                ax.plot(t[w] - t_last, np.hypot(trace.vn_m_s[w], trace.ve_m_s[w]), label=name, **style)
            else:
                yaw = np.unwrap(trace.yaw_rad[w])
                ax.plot(t[w], np.degrees(yaw - float(np.interp(0.0, t[w], yaw))), label=name, **style)
        if kind == "v":
            axis = _step_axis(sequence, seg)
            ax.set_title(f"{seg.name}: v{'N' if axis == 0 else 'E'} (m/s)", fontsize=9)
        elif kind == "tilt":
            ax.set_title(f"{seg.name}: tilt (deg), lean limit ANGLE_MAX 30", fontsize=9)
        elif kind == "speed":
            ax.set_title("silence: speed (m/s) after the last setpoint", fontsize=9)
        else:
            what = "yaw step" if seg.type_mask == 2503 else "turn into travel"
            ax.set_title(f"{seg.name}: heading change (deg), {what}", fontsize=9)
        ax.axvline(0.0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Fake autopilot ('arducopter' dynamics) vs ArduCopter SITL truth on the sysid GUIDED steps; "
                 "t = 0 at the segment's first setpoint (s)", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _step_axis(sequence: Sequence, seg) -> int:
    previous = (0.0, 0.0)
    for s in sequence.segments:
        if s is seg:
            return 0 if seg.vn_m_s != previous[0] else 1
        if s.type_mask is not None:
            previous = (s.vn_m_s, s.ve_m_s)
    raise KeyError(seg.name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the sysid folder (default: %(default)s)")
    ap.add_argument("--flights", nargs="+", default=["F2", "F1"], choices=sorted(FLIGHTS))
    ap.add_argument("--dynamics", choices=("arducopter", "ideal"), default="arducopter")
    ap.add_argument("--plot", type=Path, default=REPO / "docs/images/dynamics-fit.png")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--json", type=Path, help="write SITL's and the fake's metrics and the checks here")
    ap.add_argument("--reference", type=Path, help="write SITL's metrics (only) here, for the unit test")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="VehicleConfig override")
    args = ap.parse_args(argv)

    config = vehicle_config(args.dynamics, args.set)
    sequences: dict[str, Sequence] = {}
    truths: dict[str, Trace] = {}
    fakes: dict[str, Trace] = {}
    sitl_metrics: dict[str, dict] = {}
    fake_metrics: dict[str, dict] = {}
    checks: dict[str, list[Check]] = {}
    for flight in args.flights:
        folder = args.data / FLIGHTS[flight]
        if not (folder / "sent.jsonl").exists():
            print(f"no SITL flight at {folder}", file=sys.stderr)
            return 2
        sequences[flight], truths[flight] = load_sitl_flight(folder)
        fakes[flight] = replay(sequences[flight], config)
        sitl_metrics[flight] = sequence_metrics(sequences[flight], truths[flight])
        fake_metrics[flight] = sequence_metrics(sequences[flight], fakes[flight])
        checks[flight] = compare(sitl_metrics[flight], fake_metrics[flight])

    print(f"fake: dynamics={config.dynamics}, replayed per flight; SITL: {SOURCE}")
    print(format_table(checks))
    failed = [c for cs in checks.values() for c in cs if not c.ok]
    print(f"\n{len(failed)} accepted metric(s) out of tolerance" + (": " if failed else ""), end="")
    print(", ".join(f"{c.segment}.{c.metric}" for c in failed))

    if not args.no_plot:
        first = args.flights[0]
        plot(args.plot, sequences[first], {f"SITL {f}": truths[f] for f in args.flights}, fakes[first],
             f"fake (replay of {first})")
        print(f"plot: {args.plot}")
    if args.json:
        out = {
            "source": SOURCE,
            "flights": {f: FLIGHTS[f] for f in args.flights},
            "vehicle_config": {k: v for k, v in asdict(config).items() if not isinstance(v, tuple)},
            "acceptance": {g: {m: asdict(t) for m, t in ms.items()} for g, ms in ACCEPTANCE.items()},
            "sitl": sitl_metrics,
            "fake": fake_metrics,
            "checks": {f: [dict(asdict(c), ok=c.ok) for c in cs] for f, cs in checks.items()},
        }
        args.json.write_text(json.dumps(out, indent=1, default=_jsonable) + "\n")
        print(f"json: {args.json}")
    if args.reference:
        ref = {
            "source": SOURCE,
            "produced_by": "tools/fit_dynamics.py --reference (SITL truth = SIM_STATE; metrics as RESULTS.md "
                           "'How the numbers are computed')",
            "flights": {f: FLIGHTS[f] for f in args.flights},
            "metrics": _rounded(sitl_metrics),
            "sequences": {f: sequence_to_dict(sequences[f]) for f in args.flights},
        }
        args.reference.parent.mkdir(parents=True, exist_ok=True)
        args.reference.write_text(json.dumps(ref, indent=1) + "\n")
        print(f"reference: {args.reference}")
    return 1 if failed else 0


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x))


def _rounded(x):
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, float):
        return round(x, 4)
    return x


if __name__ == "__main__":
    sys.exit(main())
