"""``streetnavd bench`` (docs/reference.md, sections 5 and 6): what it times and how it adds it up.

Times themselves are not tested (a timed unit test flakes on a shared machine; speed is shown by
``streetnavd bench``). Instead the bench's clock is replaced by one that advances only inside the
stages, by known amounts per call: the report must then give exactly those numbers, a frame must be
the sum of its stages, and the counts must be those of the frames asked for and of what the real
stages (which still run) returned.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from streetnavd.commands import bench
from streetnavd.core.landmark import LandmarkMatcher
from streetnavd.core.street_heading import StreetHeadingMeter
from streetnavd.core.time_offset import TimeOffsetEstimator
from streetnavd.core.vo import VisualOdometry
from streetnavd.sim.render import Renderer

KEYS = ("size", "frames", "vo_ms_p50", "vo_ms_p99", "landmark_ms_p50", "landmark_ms_p99", "frame_ms_p50",
        "frame_ms_p99")
REFERENCE = Path(__file__).resolve().parents[2] / "docs" / "reference.md"

#: What each stage costs on the fake clock (ms): VO 1, 2, 3, 4, 1, 2, ... by frame.
TIMING_MS, LANDMARK_MS, STREET_MS = 0.5, 10.0, 2.0


def _vo_ms(k: int) -> float:
    return 1.0 + k % 4


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


class _Clock:
    """``time.perf_counter`` for the bench: it only moves when a stage says so."""

    def __init__(self):
        self.now_s = 1000.0

    def perf_counter(self) -> float:
        return self.now_s

    def spend(self, ms: float) -> None:
        self.now_s += ms / 1e3


@pytest.fixture
def staged(monkeypatch):
    """The bench on the fake clock, each stage still the real one, with what it was given and gave."""
    clock = _Clock()
    seen = SimpleNamespace(poses=[], vo_ok=[], matches=[], frame_of_match=[], street_ok=[])
    monkeypatch.setattr(bench, "time", SimpleNamespace(perf_counter=clock.perf_counter))

    def wrap(cls, name, after):
        real = getattr(cls, name)

        def stage(self, *args, **kwargs):
            out = real(self, *args, **kwargs)
            after(out)
            return out

        monkeypatch.setattr(cls, name, stage)

    def rendered(self, pose, **kwargs):
        seen.poses.append((kwargs.get("t_s"), pose))
        return real_render(self, pose, **kwargs)

    real_render = Renderer.render
    monkeypatch.setattr(Renderer, "render", rendered)
    wrap(TimeOffsetEstimator, "observe", lambda _out: clock.spend(TIMING_MS))

    def vo_done(out):
        clock.spend(_vo_ms(len(seen.vo_ok)))
        seen.vo_ok.append(bool(out.ok))

    def matched(out):
        clock.spend(LANDMARK_MS)
        seen.matches.append(out)
        seen.frame_of_match.append(len(seen.vo_ok) - 1)

    def street(out):
        clock.spend(STREET_MS)
        seen.street_ok.append(bool(out.ok))

    wrap(VisualOdometry, "step", vo_done)
    wrap(LandmarkMatcher, "match", matched)
    wrap(StreetHeadingMeter, "measure", street)
    return seen


def _documented_keys() -> set[str]:
    """docs/reference.md lists every key ``bench --json`` prints: the README's eight and the ones it adds."""
    line = next(ln for ln in REFERENCE.read_text().splitlines() if ln.startswith("`bench --json` adds"))
    documented = set(KEYS) | set(re.findall(r"`([a-z0-9_]+)`", line)) - {"frame"}  # there the stage, not a key
    assert {"landmark_frames", "street_heading_frames", "camera_timing_ms_p99", "threads"} <= documented
    return documented


def test_the_bench_reports_the_stages_it_timed_and_a_frame_is_their_sum(paper, staged):
    import cv2

    cv2.setNumThreads(1)
    frames = 100  # measured: the first 79 within 20 m of wp1, then 21 beyond (the flight leaves it)
    report = json.loads(json.dumps(bench.measure(paper, (300, 300), frames)))  # JSON as it is
    assert set(report) == _documented_keys()  # every key documented, none missing
    assert report["size"] == "300x300" and report["frames"] == frames and report["threads"] == 1

    # The frames asked for, rendered along the flight at 10 Hz from the first one within thr1 of a
    # waypoint on (truth: the poses the renderer was given).
    t = np.array([ts for ts, _ in staged.poses])
    assert len(t) == frames and np.allclose(np.diff(t), 0.1)
    wps = [(w.north_m, w.east_m) for w in paper.mission.waypoints]
    near = [min(math.hypot(p.north_m - n, p.east_m - e) for n, e in wps) < 20.0 for _, p in staged.poses]
    assert near[0] and 0 < sum(near) < frames  # both kinds of frame are in the run
    # The matcher ran on exactly the frames within 20 m (truth, not the bench's own bookkeeping).
    assert staged.frame_of_match == [k for k in range(frames) if near[k]]
    assert report["landmark_frames"] == sum(near) == 79

    # Every stage as spent on the fake clock: VO 1-4 ms (25 frames each: p50 2.5, p99 4.0).
    assert report["camera_timing_ms_p50"] == report["camera_timing_ms_p99"] == pytest.approx(TIMING_MS)
    assert report["vo_ms_p50"] == pytest.approx(2.5) and report["vo_ms_p99"] == pytest.approx(4.0)
    assert report["landmark_ms_p50"] == report["landmark_ms_p99"] == pytest.approx(LANDMARK_MS)
    assert report["street_ms_p50"] == report["street_ms_p99"] == pytest.approx(STREET_MS)
    # A frame is the latency measurement + VO + (near a landmark) the matcher; the street heading
    # is timed apart. Frame k: 0.5 + (1 + k % 4) + 10 * near[k] ms.
    frame_ms = [TIMING_MS + _vo_ms(k) + LANDMARK_MS * near[k] for k in range(frames)]
    assert report["frame_ms_p50"] == pytest.approx(float(np.percentile(frame_ms, 50)), abs=1e-3)
    assert report["frame_ms_p99"] == pytest.approx(float(np.percentile(frame_ms, 99)), abs=1e-3)
    assert report["frame_ms_p50"] == pytest.approx(12.5, abs=1e-3)  # 0.5 + 2 + 10 (79 of 100 near)

    # The counts are what the real stages returned.
    assert report["vo_ok_frames"] == sum(staged.vo_ok) and len(staged.vo_ok) == frames
    assert staged.vo_ok[0] is False and report["vo_ok_frames"] >= frames - 3  # measured: 98 of 100
    assert report["landmark_fixes_accepted"] == sum(f.accepted for f in staged.matches)
    assert report["landmark_fixes_accepted"] >= 45  # measured: 55 of 79 (the rest not_in_view)
    assert len(staged.street_ok) == frames and report["street_heading_frames"] == sum(staged.street_ok)


def test_bench_command_prints_one_json_object_or_a_table_of_the_same_numbers(paper, staged, capsys, monkeypatch):
    from streetnavd.sim import scenarios

    monkeypatch.setattr(scenarios, "build_scenario", lambda *_a, **_k: paper)  # the session's, already built
    assert bench.run(_args("--frames", "4", "--size", "120x100", "--json")) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    report = json.loads(out[0])
    assert report["frames"] == 4 and report["size"] == "120x100"
    assert report["vo_ms_p50"] == pytest.approx(2.5)  # 1, 2, 3, 4 ms on the fake clock
    assert bench.run(_args("--frames", "4", "--size", "120x100")) == 0
    text = capsys.readouterr().out
    for stage in ("camera_timing", "vo", "landmark", "frame", "street"):
        row = re.search(rf"^\s+{stage}\s+p50\s+([\d.]+) ms\s+p99\s+([\d.]+) ms$", text, re.M)
        assert row, (stage, text)
        assert float(row[1]) == pytest.approx(report[f"{stage}_ms_p50"], abs=0.006)
        assert float(row[2]) == pytest.approx(report[f"{stage}_ms_p99"], abs=0.006)
    assert f"VO increments {report['vo_ok_frames']}/4" in text
    assert f"landmark fixes accepted {report['landmark_fixes_accepted']}/{report['landmark_frames']}" in text


def test_bench_rejects_bad_usage():
    assert bench.NAME == "bench" and bench.HELP
    r = subprocess.run([sys.executable, "-m", "streetnavd", "bench", "--size", "300by300"], capture_output=True,
                       text=True, timeout=120, check=False)
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr
    assert bench.run(_args("--frames", "1")) == 2
