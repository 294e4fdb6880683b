"""Fly-over demo: fly the scenario's path on a scripted trajectory, render frames, record them.

This is what ``streetnavd sim`` runs until the closed loop (navigator + fake autopilot) lands. It
writes the recorded-flight format (FORMATS.md section 3), so its output is replay input, and a
contact sheet so a person can look at the world the navigator will be judged in.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.geometry import CameraModel
from streetnavd.logs.recording import RecordingWriter, TelemetrySample
from streetnavd.sim.preview import contact_sheet, world_preview
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import Scenario
from streetnavd.sim.sensors import AhrsErrorConfig, AhrsModel, BaroErrorConfig, BaroModel
from streetnavd.sim.trajectory import TruthSample, fly_mission


@dataclass
class FlyoverResult:
    frames: int
    flight_time_s: float
    path_length_m: float
    render_ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    def percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.render_ms, q)) if self.render_ms else float("nan")


class _TelemetryModel:
    """AHRS and barometer as the recording sees them: the fake autopilot's own sensor models."""

    def __init__(self, rng: np.random.Generator):
        self.ahrs = AhrsModel(AhrsErrorConfig(), rng)
        self.baro = BaroModel(BaroErrorConfig(), rng)

    def sample(self, s: TruthSample, dt_s: float) -> TelemetrySample:
        self.ahrs.step(dt_s)
        self.baro.step(dt_s)
        p = s.pose
        roll, pitch, yaw = self.ahrs.measure(p.roll_rad, p.pitch_rad, p.yaw_rad, p.north_m, p.east_m)
        return TelemetrySample(s.t_s, roll, pitch, yaw, self.baro.measure(p.alt_m))


def run_flyover(
    scenario: Scenario,
    camera: CameraModel,
    out_dir: Path | None,
    frame_rate_hz: float = 10.0,
    seed: int = 0,
    altitude_m: float | None = None,
    progress=None,
) -> FlyoverResult:
    """Render the scripted flight; with ``out_dir`` write the recording, contact sheet and preview."""
    t_wall = time.perf_counter()
    m = scenario.mission
    truth = fly_mission(m, rate_hz=50.0, seed=seed, altitude_m=altitude_m)
    renderer = Renderer(scenario.world, camera, seed=seed + 1)
    tel = _TelemetryModel(np.random.default_rng(seed + 2))
    writer = RecordingWriter(out_dir, camera, m) if out_dir is not None else None
    every = max(1, round(50.0 / frame_rate_hz))
    res = FlyoverResult(frames=0, flight_time_s=truth[-1].t_s if truth else 0.0, path_length_m=m.path_length_m)
    sheet_frames, sheet_labels = [], []
    n_frames = math.ceil(len(truth) / every)
    sheet_every = max(1, n_frames // 16)
    try:
        for i, s in enumerate(truth):
            if i % 2 == 0:  # telemetry at 25 Hz on its own clock
                ts = tel.sample(s, 2 / 50.0)
                if writer is not None:
                    writer.add_telemetry(ts)
            if i % every:
                continue
            t0 = time.perf_counter()
            img = renderer.render(s.pose, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s)
            res.render_ms.append((time.perf_counter() - t0) * 1e3)
            if writer is not None:
                writer.add_frame(s.t_s, img)
                writer.add_truth(s.t_s, s.pose)
            if res.frames % sheet_every == 0 and len(sheet_frames) < 16:
                sheet_frames.append(img)
                sheet_labels.append(f"t={s.t_s:5.1f}s N{s.pose.north_m:6.1f} E{s.pose.east_m:6.1f} "
                                    f"y{math.degrees(s.pose.yaw_rad):4.0f}")
            res.frames += 1
            if progress is not None:
                progress(res.frames, n_frames)
    finally:
        if writer is not None:
            writer.close()
    if out_dir is not None:
        cv2.imwrite(str(out_dir / "contact_sheet.png"), contact_sheet(sheet_frames, sheet_labels))
        track = np.array([(s.pose.north_m, s.pose.east_m) for s in truth[::10]])
        cv2.imwrite(str(out_dir / "world_preview.png"), world_preview(scenario.world, m, track_ne=track))
    res.wall_s = time.perf_counter() - t_wall
    return res
