"""How good a point of an orthophoto is as a landmark (pure computation on a grey NED raster).

A landmark works in flight when (paper section 5.2, :mod:`streetnavd.core.landmark`):

- **borders**: the frame shows the landmark street's two kerbs as long parallel lines, so
  Algorithm 1 finds them and Eq. 3 gives rotation and scale. Scored by running the same border
  extraction as in flight (Canny + HoughLinesP + Algorithm 1, with the template's direction, width
  and kerb positions as hints) on the orthophoto around the point, over the area the matcher
  searches; the shorter kerb's supported length counts.
- **unique**: the template's NCC peak is the only one within the search area. Look-alike streets
  nearby make a second peak: scored by the ratio of the best *separate* peak (a valley between it
  and the main one) to the main peak, from matching the template over the surrounding orthophoto.
- **localised**: the peak is sharp in every direction. A point in the middle of a block's street
  correlates with itself shifted along the kerbs (a ridge, not a second peak), so its fix would
  slide along the street: scored by the highest correlation 1 m from the peak.
- **texture**: enough grey-level variation for the correlation to mean anything.

The total is the weakest of the four (each in [0, 1]); :data:`GOOD_SCORE` and above is a usable landmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from streetnavd.core.borders import BorderConfig, TemplateModel, angle_diff_rad, extract_borders
from streetnavd.core.landmark import separate_peak
from streetnavd.core.raster import GeoRaster, crop_north_up
from streetnavd.planning.street_width import WidthMeasurement, measure_width, street_directions_rad

GOOD_SCORE = 0.5
#: A known width and the measured one further apart than this draw a warning (issue 6).
WIDTH_DISAGREE = 0.15


@dataclass(frozen=True)
class ScoreConfig:
    template_px: int = 100
    template_gsd_m_px: float = 0.2
    search_radius_m: float = 16.0  # the matcher's largest search window (LandmarkConfig.search_max_radius_m)
    border_margin_m: float = 6.0  # ground beyond the template the border search sees (LandmarkConfig)
    # borders: shorter kerb length (m) scoring 0 and 1
    # (calibrated on the simulated city: the paper scenario's junctions, whose fixes work in flight,
    # have 5.6 to 8.6 m; Algorithm 1's retry length is 5 m at 0.2 m/px)
    kerb_zero_m: float = 3.0
    kerb_full_m: float = 7.0
    # borders: fraction of jittered placements in which Algorithm 1 finds them, scoring 0 and 1
    found_zero: float = 0.1
    found_full: float = 0.7
    # unique: second/main peak ratio scoring 1 and 0. The matcher rejects a second peak above 0.9 of
    # the main one in flight, where the main peak is lower (0.96 median) than the self-match here.
    ratio_full: float = 0.75
    ratio_zero: float = 0.95
    peak_exclusion_m: float = 0.8
    # localised: NCC 1 m from the peak scoring 1 and 0
    ring_m: float = 1.0
    ring_full: float = 0.75
    ring_zero: float = 0.95
    # texture: grey-level standard deviation (DN) scoring 0 and 1
    texture_zero_dn: float = 6.0
    texture_full_dn: float = 18.0
    width_profile_m: float = 60.0  # along the street, both sides of the junction


@dataclass
class LandmarkScore:
    """The rating of one point; ``components`` are each in [0, 1], ``total`` is their minimum."""

    north_m: float
    east_m: float
    total: float
    components: dict[str, float]
    street_width_m: float = float("nan")  # the width the template goes out with
    width_source: str = "none"  # "csv" | "mission" | "map" | "measured" | "none"
    width_measured_m: float = float("nan")
    width_confident: bool = False
    street_angle_rad: float = float("nan")  # template image angle of the landmark street
    kerb_length_m: float = float("nan")  # median over the placements where the kerbs were found
    second_peak_ratio: float = float("nan")
    ring_ncc: float = float("nan")
    texture_dn: float = float("nan")
    notes: list[str] = field(default_factory=list)
    template: np.ndarray | None = field(default=None, repr=False)
    model: TemplateModel | None = field(default=None, repr=False)

    @property
    def good(self) -> bool:
        return self.total >= GOOD_SCORE

    def describe(self) -> str:
        comp = " ".join(f"{k} {v:.2f}" for k, v in self.components.items())
        width = f"street {self.street_width_m:.1f} m ({self.width_source})" if math.isfinite(self.street_width_m) \
            else "street width unknown"
        return f"score {self.total:.2f} [{comp}], {width}"


def _ramp(value: float, zero: float, full: float) -> float:
    """0 at ``zero``, 1 at ``full``, linear between (either direction)."""
    if not math.isfinite(value):
        return 0.0
    return float(min(1.0, max(0.0, (value - zero) / (full - zero))))


def correlation_scores(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                       template: np.ndarray, config: ScoreConfig) -> tuple[float, float]:
    """(second-peak ratio, NCC on the ring ``ring_m`` from the peak) of the template over its surroundings."""
    g = config.template_gsd_m_px
    r_px = round(config.search_radius_m / g)
    big = crop_north_up(gray, raster, north_m, east_m, template.shape[1] + 2 * r_px, g)
    res = cv2.matchTemplate(big, template, cv2.TM_CCOEFF_NORMED)
    res = np.nan_to_num(res, nan=0.0)
    iy, ix = r_px, r_px  # the template's own place
    main = float(res[iy, ix])
    if not main > 0:
        return 1.0, 1.0
    second = separate_peak(res, iy, ix, max(1, round(config.peak_exclusion_m / g)))[0]
    ring_px = config.ring_m / g
    ang = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    ry = np.clip(np.rint(iy + ring_px * np.sin(ang)).astype(int), 0, res.shape[0] - 1)
    rx = np.clip(np.rint(ix + ring_px * np.cos(ang)).astype(int), 0, res.shape[1] - 1)
    return max(second, 0.0) / main, float(res[ry, rx].max()) / main


def quick_score(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                config: ScoreConfig = ScoreConfig()) -> float:
    """The cheap part of :func:`score_point` (texture, uniqueness, localisation): a pre-filter for searches."""
    tpl = crop_north_up(gray, raster, north_m, east_m, config.template_px, config.template_gsd_m_px)
    ratio, ring = correlation_scores(gray, raster, north_m, east_m, tpl, config)
    return min(_ramp(float(tpl.std()), config.texture_zero_dn, config.texture_full_dn),
               _ramp(ratio, config.ratio_zero, config.ratio_full), _ramp(ring, config.ring_zero, config.ring_full))


@dataclass(frozen=True)
class StreetEvidence:
    """Streets with a confidently measured width at a point, and the point moved onto their centre lines."""

    confident_streets: int
    strength_dn: float  # weakest kerb step of the confident streets
    north_m: float  # snapped
    east_m: float


def street_evidence(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                    config: ScoreConfig = ScoreConfig(), snap: bool = True) -> StreetEvidence:
    """Measure the two main directions' widths; with ``snap`` move onto the confident streets' centre
    lines (at a junction: its centre) and measure again there."""
    g = config.template_gsd_m_px
    profile_px = round(config.width_profile_m / g)
    n, e = north_m, east_m
    confident: list[WidthMeasurement] = []
    for _round in range(2 if snap else 1):
        patch = crop_north_up(gray, raster, n, e, profile_px, g)
        c0 = profile_px // 2 - config.template_px // 2
        dirs = street_directions_rad(patch[c0: c0 + config.template_px, c0: c0 + config.template_px])
        confident = [m for m in (measure_width(patch, g, a, along_m=config.width_profile_m,
                                               across_m=0.66 * config.width_profile_m) for a in dirs) if m.confident]
        if not snap or not confident or _round == 1:
            break
        for m in confident:
            dn, de = m.centre_ne_m()
            n, e = n + dn, e + de
        if math.hypot(n - north_m, e - east_m) > 0.5 * config.template_px * g:
            return StreetEvidence(0, 0.0, north_m, east_m)  # ran off to another street
    strength = min((m.strength_dn for m in confident), default=0.0)
    return StreetEvidence(len(confident), strength, n, e)


def _kerb_runs_m(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float, model: TemplateModel,
                 config: ScoreConfig, jitter_m: float = 0.6) -> np.ndarray:
    """Shorter kerb (m, 0 when not found) that Algorithm 1 finds with the template's hints, as in flight,
    on a 3x3 grid of placements ``jitter_m`` apart: a kerb near Algorithm 1's length threshold is
    found or not depending on sub-pixel placement, as from frame to frame in flight."""
    offs = (-jitter_m, 0.0, jitter_m)
    return np.array([_kerb_length_once(gray, raster, north_m + dn, east_m + de, model, config)
                     for dn in offs for de in offs])


def _kerb_length_once(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float, model: TemplateModel,
                      config: ScoreConfig) -> float:
    g = config.template_gsd_m_px
    size = config.template_px + 2 * round((config.search_radius_m / 2 + config.border_margin_m) / g)
    patch = crop_north_up(gray, raster, north_m, east_m, size, g)
    b = model.borders
    n_hint = np.array([-math.sin(b.angle_rad), math.cos(b.angle_rad)])
    centre = np.array([(size - 1) / 2.0, (size - 1) / 2.0])
    offs = model.border_offsets_from_centre_px()
    expected = (float(n_hint @ centre + offs[0]), float(n_hint @ centre + offs[1]))
    res = extract_borders(patch, BorderConfig(), direction_hint_rad=b.angle_rad, width_hint_px=model.width_px,
                          street_polarity=1, expected_offsets_px=expected, offset_tol_px=1.0 / g)
    if not res.ok or res.border1 is None or res.border2 is None:
        return 0.0
    return min(res.border1.length_px, res.border2.length_px) * g


def score_point(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                known_width_m: float | None = None, config: ScoreConfig = ScoreConfig(),
                width_source: str = "csv") -> LandmarkScore:
    """Rate ``(north_m, east_m)`` as a landmark; the template and its border model come with the score.

    ``known_width_m`` (from the CSV or a street map, named by ``width_source``) wins over the measured width.
    """
    g = config.template_gsd_m_px
    tpl = crop_north_up(gray, raster, north_m, east_m, config.template_px, g)
    notes: list[str] = []
    texture = float(tpl.std())
    ratio, ring = correlation_scores(gray, raster, north_m, east_m, tpl, config)
    comps = {"texture": _ramp(texture, config.texture_zero_dn, config.texture_full_dn),
             "unique": _ramp(ratio, config.ratio_zero, config.ratio_full),
             "localised": _ramp(ring, config.ring_zero, config.ring_full), "borders": 0.0}
    score = LandmarkScore(north_m, east_m, 0.0, comps, second_peak_ratio=ratio, ring_ncc=ring, texture_dn=texture,
                          notes=notes, template=tpl)
    # Width and direction: the measured street(s) at the point, the known width where given.
    profile_px = round(config.width_profile_m / g)
    patch = crop_north_up(gray, raster, north_m, east_m, profile_px, g)
    half = config.template_px // 2
    c0 = profile_px // 2 - half
    directions = street_directions_rad(patch[c0: c0 + config.template_px, c0: c0 + config.template_px])
    measured = [measure_width(patch, g, a, along_m=config.width_profile_m, across_m=0.66 * config.width_profile_m)
                for a in directions]
    measured.sort(key=lambda m: (not m.confident, -m.strength_dn if m.ok else 0.0))
    if known_width_m is not None:
        nearest = min((m for m in measured if m.ok), key=lambda m: abs(m.width_m / known_width_m - 1.0), default=None)
        if nearest is not None and abs(nearest.width_m / known_width_m - 1.0) > WIDTH_DISAGREE:
            notes.append(f"known street width {known_width_m:g} m but measured {nearest.width_m:.1f} m "
                         f"({100 * (nearest.width_m / known_width_m - 1):+.0f}%): check it")
    best: tuple[float, WidthMeasurement, TemplateModel, float, float] | None = None
    for m in measured:
        width = known_width_m if known_width_m is not None else m.width_m
        if not math.isfinite(width):
            continue
        try:
            model = TemplateModel.build(tpl, g, width)
        except ValueError:
            continue
        if not model.ok or angle_diff_rad(model.borders.angle_rad, m.angle_rad) > math.radians(6.0):
            continue
        runs = _kerb_runs_m(gray, raster, north_m, east_m, model, config)
        found = runs > 0
        kerb_m = float(np.median(runs[found])) if found.any() else 0.0
        # How often the borders are found (frames in flight), and how long they are when found.
        borders = min(_ramp(float(found.mean()), config.found_zero, config.found_full),
                      _ramp(kerb_m, config.kerb_zero_m, config.kerb_full_m))
        key = borders + (0.1 if m.confident else 0.0)
        if known_width_m is not None and m.ok:
            key -= abs(m.width_m / known_width_m - 1.0)  # the street the known width belongs to
        if best is None or key > best[0]:
            best = (key, m, model, kerb_m, borders)
    if best is None:
        notes.append("no street with two parallel kerbs at the point")
        if measured and not any(m.ok for m in measured):
            notes.append("no kerb pair in the cross profiles")
    else:
        _key, m, model, kerb_m, borders = best
        comps["borders"] = borders
        score.model = model
        score.street_angle_rad = float(model.borders.angle_rad)
        score.kerb_length_m = kerb_m
        score.width_measured_m = m.width_m
        score.width_confident = m.confident
        if known_width_m is not None:
            score.street_width_m, score.width_source = known_width_m, width_source
        else:
            score.street_width_m, score.width_source = m.width_m, "measured"
            if not m.confident:
                # An unconfirmed width makes Eq. 3's scale unreliable: usable only with a known width.
                comps["width"] = 0.4
                notes.append("street width measured on one side only: give street_width_m in the CSV")
    for name, low in (("texture", "too little texture"), ("unique", "look-alike street nearby (second NCC peak)"),
                      ("localised", "correlation peak not sharp (mid-block street or flat area)"),
                      ("borders", "kerbs short or broken")):
        if comps[name] < GOOD_SCORE and not (name == "borders" and best is None):
            notes.append(low)
    score.total = float(min(comps.values()))
    return score
