"""tools/evaluate.py tabulates the per-seed reports and judges the targets (reports given, --resume)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _report(rms, mx, near, vo=False, budget=None):
    r = {"mission_complete": True, "rms_error_m": rms, "max_error_m": mx, "rms_error_near_landmarks_m": near,
         "final_error_m": 0.5, "landmark_fixes_accepted": 0 if vo else 300, "landmark_fixes_rejected": 10,
         "frame_ms_p50": 2.0, "frame_ms_p99": 12.0, "sim_wall_s": 30.0}
    if not vo:
        r["fix_error_m"] = {"count": 300, "p50": 0.5}
        r["attitude_error_budget"] = budget or {"tilt_rms_m": 0.7, "tilt_max_m": 1.5, "rest_rms_m": 0.4,
                                                "rest_max_m": 1.0}
    return r


def _run(tmp_path, reports):
    for name, rep in reports.items():
        (tmp_path / name).write_text(json.dumps(rep))
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "evaluate.py"), "--seeds", "0-1", "--resume",
                        "--out", str(tmp_path)], check=False, capture_output=True, text=True, timeout=60)
    return p, json.loads((tmp_path / "summary.json").read_text())


def test_targets_met_gives_exit_0_and_the_table(tmp_path):
    p, s = _run(tmp_path, {"seed00-landmarks.json": _report(0.8, 1.8, 0.7),
                           "seed00-vo_only.json": _report(5, 9, 5, True),
                           "seed01-landmarks.json": _report(0.6, 1.2, 0.5),
                           "seed01-vo_only.json": _report(4, 6, 4, True)})
    assert p.returncode == 0, p.stdout + p.stderr
    assert s["targets_met"] and s["seeds_beating_paper"] == 2
    assert s["median"]["rms_error_m"] == 0.7 and s["worst"]["max_error_m"] == 1.8
    assert s["worst"]["vo_only_max_error_m_min"] == 6
    md = (tmp_path / "summary.md").read_text()
    assert "| 0 | True | 0.8 | 1.8 | 0.7 |" in md and "0.4 / 1.0" in md


def test_a_missed_target_gives_exit_1(tmp_path):
    # Seed 1 misses max <= 2.0 (and the paper's 2.8 m); the VO-only baseline of seed 0 drifts too little.
    p, s = _run(tmp_path, {"seed00-landmarks.json": _report(0.8, 1.8, 0.7),
                           "seed00-vo_only.json": _report(2, 4, 2, True),
                           "seed01-landmarks.json": _report(0.9, 3.0, 0.8),
                           "seed01-vo_only.json": _report(4, 6, 4, True)})
    assert p.returncode == 1
    assert not s["targets_met"] and s["seeds_beating_paper"] == 1
