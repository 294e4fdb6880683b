"""``streetnavd bench`` (FORMATS.md sections 5 and 6): keys, units and usage errors. Times are not tested."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from streetnavd.commands import bench

KEYS = ("size", "frames", "vo_ms_p50", "vo_ms_p99", "landmark_ms_p50", "landmark_ms_p99", "frame_ms_p50",
        "frame_ms_p99")


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(argv)


def test_bench_report_has_the_documented_keys(paper):
    import cv2

    cv2.setNumThreads(1)
    report = json.loads(json.dumps(bench.measure(paper, (200, 160), 12)))  # JSON-serialisable as it is
    for key in KEYS:
        assert key in report, key
    assert report["size"] == "200x160" and report["frames"] == 12
    assert report["threads"] == 1
    assert report["landmark_frames"] > 0  # the timed frames start at the first landmark
    for stage in ("camera_timing", "vo", "landmark", "frame", "street"):
        p50, p99 = report[f"{stage}_ms_p50"], report[f"{stage}_ms_p99"]
        assert 0 < p50 <= p99
    # A frame is the latency measurement and VO plus, near landmarks, the matcher.
    assert report["frame_ms_p50"] >= report["vo_ms_p50"]
    assert 0 <= report["street_heading_frames"] <= 12  # the paper scenario's mission has a street map


def test_bench_command_prints_one_json_object_or_a_table(paper, capsys, monkeypatch):
    from streetnavd.sim import scenarios

    monkeypatch.setattr(scenarios, "build_scenario", lambda *_a, **_k: paper)  # the session's, already built
    assert bench.run(_args("--frames", "3", "--size", "120x100", "--json")) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and set(KEYS) <= set(json.loads(out[0]))
    assert bench.run(_args("--frames", "3", "--size", "120x100")) == 0
    text = capsys.readouterr().out
    assert "landmark" in text and "p99" in text


def test_bench_rejects_bad_usage():
    assert bench.NAME == "bench" and bench.HELP
    r = subprocess.run([sys.executable, "-m", "streetnavd", "bench", "--size", "300by300"], capture_output=True,
                       text=True, timeout=120, check=False)
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr
    assert bench.run(_args("--frames", "1")) == 2

