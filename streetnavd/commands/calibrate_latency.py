"""``streetnavd calibrate-latency``: measure the camera's latency once, on the ground.

In flight the daemon measures the latency from the images (core/time_offset.py): between two
frames the picture turns by what the attitude history says the camera turned, at the right
latency only. That needs rotation. An airframe without vibration (ArduPilot SITL; a very smooth
real one) gives too little of it, and the daemon then flies on ``camera.latency_ms`` with a
warning. This command measures it once with the rotation supplied by hand:

  1. the vehicle powered, the companion running, the camera looking at textured ground or a
     textured wall 1-5 m away (grass, gravel, a carpet; not a plain floor), props off;
  2. ``streetnavd calibrate-latency --config /etc/streetnavd/streetnavd.yaml --duration-s 30``;
  3. while it records, rock the vehicle by hand: roll and pitch +-10-20 deg, about once a second,
     and turn it a little; keep the camera's view on the texture;
  4. it prints the latency with its uncertainty and the line for the config
     (``camera: latency_ms: ...``; keep ``estimate_latency: true`` to let flights refine it).

The same measurement runs over a recorded flight (``--recording DIR``, FORMATS.md recorded-flight
format, frames stamped on arrival). The live mode writes what it recorded to ``--record DIR``
(default: a temporary folder) so the measurement can be repeated and checked.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

NAME = "calibrate-latency"
HELP = "measure the camera's latency (exposure to arrival) from frames + attitude: live on the ground, or a recording"
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="daemon config: its mavlink link and camera are used (live)")
    src.add_argument("--recording", type=Path, help="a recorded flight (frames.csv stamped on arrival)")
    parser.add_argument("--duration-s", type=float, default=30.0, help="live: how long to record (default 30)")
    parser.add_argument("--record", type=Path, default=None,
                        help="live: keep the recording here (default: a temporary folder, removed)")
    parser.add_argument("--json", type=Path, default=None, help="write the result as JSON")


def run(args: argparse.Namespace) -> int:
    from streetnavd.commands.replay import measure_latency
    from streetnavd.logs.recording import Recording

    if args.recording is not None:
        rec = Recording(args.recording)
        return _report(measure_latency(rec), len(rec), args.json)
    if not 5.0 <= args.duration_s <= 600.0:
        print("calibrate-latency: --duration-s must be within 5..600 s", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="streetnavd-latency-") as tmp:
        out = args.record if args.record is not None else Path(tmp)
        n = record_live(args.config, out, args.duration_s)
        rec = Recording(out)
        code = _report(measure_latency(rec), n, args.json)
        if args.record is not None:
            print(f"recording: {out}")
        return code


def record_live(config_path: Path, out: Path, duration_s: float) -> int:
    """Frames from the configured camera and ATTITUDE from the configured link, for ``duration_s``."""
    from streetnavd.commands.run import _make_source, camera_model_of, signing_key_of
    from streetnavd.config import load_config
    from streetnavd.errors import InputError
    from streetnavd.logs.recording import RecordingWriter, TelemetrySample
    from streetnavd.mission import load_mission
    from streetnavd.onboard.vehicle_link import VehicleLink

    cfg = load_config(config_path)
    camera = camera_model_of(cfg)
    mission = load_mission(cfg.mission) if cfg.mission is not None and cfg.camera.source == "sim" else None
    key = signing_key_of(cfg)
    link = VehicleLink(cfg.mavlink.url, cfg.mavlink.system_id, cfg.mavlink.component_id,
                       signing_key=key, require_signing=cfg.mavlink.signing.require)
    source = _make_source(cfg, camera, mission, link)
    written_t = -float("inf")
    n_frames = 0
    try:
        with RecordingWriter(out, camera, with_truth=False) as writer:
            t0 = time.monotonic()
            next_print = t0
            streams = False
            while (now := time.monotonic()) - t0 < duration_s:
                link.poll(now)
                if link.heartbeat_due(now):
                    link.send_heartbeat(now)
                if not streams and link.state.last_heartbeat_s is not None:
                    link.request_streams()
                    streams = True
                for s in link.attitude_samples():
                    if s.t_s > written_t:
                        writer.add_telemetry(TelemetrySample(s.t_s, s.roll_rad, s.pitch_rad, s.yaw_rad,
                                                             link.state.alt_m or 0.0))
                        written_t = s.t_s
                frame = source.latest()
                if frame is not None:
                    writer.add_frame(frame.t_s, frame.image)
                    n_frames += 1
                if now >= next_print:
                    next_print = now + 5.0
                    print(f"  {now - t0:4.0f} s: {n_frames} frames, link "
                          f"{'up' if link.state.last_heartbeat_s is not None else 'waiting'}; rock the vehicle",
                          file=sys.stderr)
                time.sleep(0.002)
    finally:
        source.close()
        link.close()
    if n_frames < 50 or written_t == -float("inf"):
        raise InputError(f"calibrate-latency: recorded {n_frames} frames and "
                         f"{'no' if written_t == -float('inf') else 'some'} ATTITUDE: need both "
                         "(is the camera delivering, is the autopilot on the link?)")
    return n_frames


def _report(timing, n_frames: int, json_path: Path | None) -> int:
    rep = timing.report()
    ok = timing.trusted
    if ok:
        print(f"camera latency: {timing.latency_s * 1e3:.1f} ms +- {timing.std_s * 1e3:.1f} ms "
              f"({timing.pairs} frame pairs of {n_frames} frames)")
        print(f"config: camera: {{latency_ms: {timing.latency_s * 1e3:.0f}}}")
    else:
        est = rep.get("camera_latency_ms")
        print(f"camera latency: not measured ({timing.pairs} frame pairs of {n_frames} frames; best guess "
              f"{'-' if est is None else f'{est:.1f} ms'}, not sharp enough): rock the vehicle harder, over more "
              "texture, for longer", file=sys.stderr)
    if json_path is not None:
        json_path.write_text(json.dumps({**rep, "trusted": ok, "frames": n_frames}, indent=2) + "\n")
    return 0 if ok else 1
