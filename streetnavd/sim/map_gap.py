"""The map is not the flight: the orthophoto a mission's templates are cut from is another capture
of the same city than the one the camera sees.

A :class:`MapCapture` says how that other capture differs, drawn per seed within the ranges of a
named gap:

- every gap: the surfaces' fine texture (grain of asphalt and lawns, leaf clumps, stains) is the map's own
  draw, not the flight day's (a surface is never imaged twice alike);
- ``weeks``: parked cars moved, removed or added (40 % or more), moving cars elsewhere; the sun 30-90 deg
  round and 10-25 deg higher or lower (shadows move and change length); another tone curve and contrast
  (gamma 0.8-1.25); the map made at 0.25-0.3 m/px, resampled, JPEG quality 70-80;
- ``season``: ``weeks``, plus most parked cars changed (75-95 %: on the OrthoLoC pair, a summer map and
  an autumn flight, hardly a car is where it was), tree canopies 20-30 % larger or smaller in another
  tone (leaf-off shows the ground below), grass and parks in other tones, road markings worn or repainted;
- ``years``: ``season``, plus buildings added and removed, streets resurfaced (another tone, the markings
  moved), and a non-true orthophoto: roofs, trees and cars leaning away from the survey frames' nadirs
  by height x tan(view angle);
- ``none``: the map is the very image the camera renders (the old, flattering simulator).

:func:`streetnavd.sim.city.generate_world` draws the flight-day city; given a capture it draws the same
city's permanent parts from the same random stream and its changing parts from another, then
:func:`finish_map` applies what the survey camera did (lean, tone, resolution, compression).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

GAPS = ("none", "weeks", "season", "years")
DEFAULT_MAP_GAP = "season"
#: Part of the map cache key: bump when the capture's drawing changes. 2: the map's own texture,
#: season and years change 75-95 % of the parked cars.
MAP_FORMAT_VERSION = 2


@dataclass(frozen=True)
class MapCapture:
    gap: str
    #: Share of the flight day's parked cars that the map shows elsewhere or not at all (each
    #: removed one is replaced, elsewhere along the kerb, with probability ``car_replace``).
    cars_changed: float = 0.0
    car_replace: float = 0.6
    #: The map's sun relative to the flight day's (deg); elevation kept within 15-75 deg.
    sun_azimuth_delta_deg: float = 0.0
    sun_elevation_delta_deg: float = 0.0
    #: Tone curve out = 255 * (in / 255) ** gamma, then contrast about mid-grey, then a colour cast.
    gamma: float = 1.0
    contrast: float = 1.0
    cast_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: The map's own resolution (m/px) before it is resampled to the world grid, and its JPEG quality.
    map_gsd_m_px: float | None = None
    jpeg_quality: int | None = None
    #: Seasons: canopy radius factor and tone (BGR), share of the canopy that lets the ground show
    #: through (leaf-off), grass tone gain (BGR), markings worn (share faded, and how much).
    canopy_scale: float = 1.0
    canopy_tone_bgr: tuple[int, int, int] | None = None
    canopy_see_through: float = 0.0
    grass_gain_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    marking_worn_share: float = 0.0
    marking_fade: float = 0.0
    #: Years: buildings removed (share) and added (count per square km), streets resurfaced
    #: (count), and the survey's height for the non-true orthophoto (m; None: a true orthophoto)
    #: with its frames' spacing (m).
    buildings_removed: float = 0.0
    buildings_added_per_km2: float = 0.0
    resurfaced_streets: int = 0
    survey_alt_m: float | None = None
    survey_frame_m: float = 200.0

    @classmethod
    def for_gap(cls, gap: str, seed: int) -> MapCapture | None:
        """The capture of ``gap`` for world ``seed`` (None for ``none``)."""
        if gap not in GAPS:
            raise ValueError(f"unknown map gap {gap!r} (known: {', '.join(GAPS)})")
        if gap == "none":
            return None
        rng = np.random.default_rng([seed, 7717, GAPS.index(gap)])
        sign = lambda: float(rng.choice([-1.0, 1.0]))  # noqa: E731
        kw: dict = {
            "gap": gap,
            "cars_changed": float(rng.uniform(0.4, 0.6)),
            "sun_azimuth_delta_deg": sign() * float(rng.uniform(30.0, 90.0)),
            "sun_elevation_delta_deg": sign() * float(rng.uniform(10.0, 25.0)),
            "gamma": float(math.exp(rng.uniform(math.log(0.8), math.log(1.25)))),
            "contrast": float(rng.uniform(0.8, 1.2)),
            "cast_bgr": tuple(float(v) for v in rng.uniform(0.93, 1.07, 3)),
            "map_gsd_m_px": float(rng.uniform(0.25, 0.30)),
            "jpeg_quality": int(rng.integers(70, 81)),
        }
        if gap in ("season", "years"):
            leaf_off = bool(rng.random() < 0.5)
            kw.update(
                cars_changed=float(rng.uniform(0.75, 0.95)),
                canopy_scale=float(1.0 + (-1.0 if leaf_off else 1.0) * rng.uniform(0.2, 0.3)),
                canopy_tone_bgr=((70, 95, 105) if leaf_off else (45, 110, 60)),
                canopy_see_through=float(rng.uniform(0.35, 0.6)) if leaf_off else 0.0,
                grass_gain_bgr=((1.15, 0.9, 1.2) if leaf_off else (0.9, 1.12, 0.95)),
                marking_worn_share=float(rng.uniform(0.3, 0.6)),
                marking_fade=float(rng.uniform(0.4, 0.8)),
            )
        if gap == "years":
            kw.update(
                buildings_removed=float(rng.uniform(0.05, 0.12)),
                buildings_added_per_km2=float(rng.uniform(40.0, 80.0)),
                resurfaced_streets=int(rng.integers(1, 4)),
                survey_alt_m=float(rng.uniform(500.0, 900.0)),
            )
        return cls(**kw)

    def tag(self) -> dict:
        return {"map_format": MAP_FORMAT_VERSION, **asdict(self)}


def sun_of_map(capture: MapCapture, flight_azimuth_deg: float, flight_elevation_deg: float) -> tuple[float, float]:
    az = (flight_azimuth_deg + capture.sun_azimuth_delta_deg) % 360.0
    el = flight_elevation_deg + capture.sun_elevation_delta_deg
    if not 15.0 <= el <= 75.0:  # the other way round stays a plausible sun
        el = flight_elevation_deg - capture.sun_elevation_delta_deg
    return az, float(np.clip(el, 15.0, 75.0))


def finish_map(bgr: np.ndarray, height_dm: np.ndarray, material: np.ndarray, gsd_m_px: float,
               capture: MapCapture, rng: np.random.Generator, roof_label: int) -> None:
    """What the survey camera and the map's maker did, in place: lean (non-true ortho), tone,
    resolution and compression."""
    if capture.survey_alt_m is not None:
        _lean(bgr, height_dm, material, gsd_m_px, capture, rng, roof_label)
    _tone(bgr, capture)
    if capture.map_gsd_m_px is not None:
        _resample_and_compress(bgr, gsd_m_px, capture)


def _lean(bgr: np.ndarray, height_dm: np.ndarray, material: np.ndarray, gsd_m_px: float, capture: MapCapture,
          rng: np.random.Generator, roof_label: int) -> None:
    """A non-true orthophoto: everything above the ground is drawn displaced away from the nadir of
    the survey frame it came from, by height x (distance from nadir / survey height); the walls
    facing the nadir show between footprint and roof."""
    h, w = height_dm.shape
    frame_px = capture.survey_frame_m / gsd_m_px
    # Each mosaic cell comes from one survey frame whose nadir is near the cell's centre.
    jitter = rng.uniform(-0.15, 0.15, size=(int(h / frame_px) + 2, int(w / frame_px) + 2, 2)) * frame_px
    rows, cols = np.nonzero(height_dm >= 5)  # 0.5 m and up: cars, trees, buildings
    if rows.size == 0:
        return
    ci, cj = (rows / frame_px).astype(int), (cols / frame_px).astype(int)
    nadir_r = (ci + 0.5) * frame_px + jitter[ci, cj, 0]
    nadir_c = (cj + 0.5) * frame_px + jitter[ci, cj, 1]
    k = height_dm[rows, cols].astype(np.float32) / 10.0 / capture.survey_alt_m
    dst_r = np.clip(np.rint(rows + (rows - nadir_r) * k), 0, h - 1).astype(np.intp)
    dst_c = np.clip(np.rint(cols + (cols - nadir_c) * k), 0, w - 1).astype(np.intp)
    src = bgr[rows, cols].copy()
    # Where a raised thing stood, the map now shows its nadir-facing side: a wall (darker than
    # the roof), a trunk and the shaded side of a crown, a car's flank.
    side = np.where(material[rows, cols] == roof_label, 0.55, 0.7).astype(np.float32)[:, None]
    bgr[rows, cols] = (src.astype(np.float32) * side).astype(np.uint8)
    order = np.argsort(height_dm[rows, cols], kind="stable")  # the tallest drawn last wins
    bgr[dst_r[order], dst_c[order]] = src[order]
    # Rounding leaves one-pixel cracks inside moved roofs; a 3x3 median closes them.
    moved = np.zeros((h, w), np.uint8)
    moved[dst_r, dst_c] = 1
    moved = cv2.dilate(moved, np.ones((3, 3), np.uint8))
    med = cv2.medianBlur(bgr, 3)
    np.copyto(bgr, med, where=moved[..., None].astype(bool))


def _tone(bgr: np.ndarray, capture: MapCapture) -> None:
    lut = np.arange(256, dtype=np.float32) / 255.0
    lut = 255.0 * lut**capture.gamma
    lut = 127.5 + (lut - 127.5) * capture.contrast
    for ch in range(3):
        table = np.clip(lut * capture.cast_bgr[ch], 0, 255).astype(np.uint8)
        bgr[..., ch] = cv2.LUT(bgr[..., ch], table)


def _resample_and_compress(bgr: np.ndarray, gsd_m_px: float, capture: MapCapture) -> None:
    h, w = bgr.shape[:2]
    f = gsd_m_px / float(capture.map_gsd_m_px)
    small = cv2.resize(bgr, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
    if capture.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, capture.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding of the map failed")
        small = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    bgr[:] = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
