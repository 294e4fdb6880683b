#!/usr/bin/env python3
"""Wrong-match stress campaign of the landmark matcher (issue 8 item 5; see streetnavd/sim/stress.py).

    .venv/bin/python tools/stress_landmarks.py --seeds 0-2 --trials 100 [--map-gap season] [--json FILE]

For each seed's paper scenario: ``--trials`` frames per category (true, look_alike,
far_prediction, lighting, occlusion, away). Prints accepted / wrong (accepted with error > 3 m)
/ rejections per category. Exit status 1 when any wrong fix was accepted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2

from streetnavd.sim.scenarios import build_scenario
from streetnavd.sim.stress import CATEGORIES, StressCampaign


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0", help="e.g. 0-2 or 0,3,5 (default 0)")
    ap.add_argument("--trials", type=int, default=100, help="frames per category and seed (default 100)")
    ap.add_argument("--categories", default=",".join(CATEGORIES))
    ap.add_argument("--json", type=Path, default=None, help="write the counts as JSON")
    ap.add_argument("--map-gap", default="season", choices=("none", "weeks", "season", "years"),
                    help="templates from another capture than the frames (default season; sim --map-gap)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cats = [c for c in args.categories.split(",") if c]
    unknown = set(cats) - set(CATEGORIES)
    if unknown:
        ap.error(f"unknown categories {sorted(unknown)}; choose from {', '.join(CATEGORIES)}")
    results, wrong, t0 = {}, 0, time.perf_counter()
    for seed in _seeds(args.seeds):
        scenario = build_scenario("paper", seed, map_gap=args.map_gap)
        camp = StressCampaign(scenario)

        def progress(done: int, total: int, seed: int = seed) -> None:
            if sys.stderr.isatty():
                print(f"\rseed {seed}: {done}/{total}", end="", file=sys.stderr)

        rep = camp.run(args.trials, seed=seed, categories=cats, progress=progress)
        if sys.stderr.isatty():
            print(file=sys.stderr)
        print(f"seed {seed}:")
        print("\n".join("  " + line for line in rep.lines()))
        results[str(seed)] = rep.as_dict()
        wrong += rep.wrong
    total = {c: {k: sum(r["categories"][c][k] for r in results.values()) for k in ("trials", "accepted", "wrong")}
             for c in cats}
    print(f"all seeds: {json.dumps(total)}; wrong fixes {wrong}; {time.perf_counter() - t0:.0f} s")
    if args.json is not None:
        args.json.write_text(json.dumps({"seeds": results, "total": total, "wrong_fixes": wrong}, indent=2) + "\n")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
