#!/usr/bin/env python3
"""Fuzz the daemon's MAVLink input at scale (issue 8 item 6); prints a JSON summary.

    .venv/bin/python tools/fuzz_mavlink.py --frames 100000 --seed 0 [--json out.json]

Three runs of ``--frames`` datagrams each (valid frames with random values, mutated frames --
a third with the CRC fixed so the mutation reaches the decoder -- and random bytes; see
streetnavd/sim/mavlink_fuzz.py):

1. ``parser``: straight into a pymavlink parser and the daemon's message handling
   (VehicleLink._handle), datagram by datagram;
2. ``udp``: over a real loopback UDP socket into a VehicleLink (udpin) polled between batches,
   then one valid HEARTBEAT that must still be heard;
3. ``udp_signed``: the same into a link that requires signing.

Exit status 0 when nothing escaped (no exception) and every link still heard the heartbeat.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from streetnavd.mavlink.signing import key_from_passphrase
from streetnavd.sim.mavlink_fuzz import daemon_handler, fuzz_link_over_udp, fuzz_parser


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000, help="datagrams per run (default 100000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    handle, link = daemon_handler()
    try:
        parser = fuzz_parser(args.frames, seed=args.seed, handle=handle)
        parser_state = {"bad_values": link.state.bad_values, "reboots_believed": link.state.reboots}
    finally:
        link.close()
    udp = fuzz_link_over_udp(args.frames, seed=args.seed + 1)
    signed = fuzz_link_over_udp(args.frames, seed=args.seed + 2, signing_key=key_from_passphrase("fuzz"))
    summary = {
        "frames_per_run": args.frames,
        "seed": args.seed,
        "parser": {**parser.as_dict(), **parser_state},
        "udp": udp.as_dict(),
        "udp_signed": signed.as_dict(),
        "total_datagrams": parser.datagrams + udp.stats.datagrams + signed.stats.datagrams,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    ok = (not parser.exceptions and not udp.stats.exceptions and not signed.stats.exceptions
          and udp.heartbeat_after_storm and signed.heartbeat_after_storm
          and udp.link_handler_errors == 0 and signed.link_handler_errors == 0)
    summary["ok"] = ok
    text = json.dumps(summary, indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
