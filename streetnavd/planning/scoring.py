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
- **localised**: the fix is pinned in every direction. A point in the middle of a block's street
  correlates with itself shifted along the kerbs (a ridge, not a second peak), so its fix would
  slide along the street: scored by the highest correlation 1 m from the peak, and by the kerb-like
  lines *across* the street in the template (:func:`~streetnavd.planning.prep.cross_structure_m`:
  a side street's kerbs, a corner). On a real map parked cars and tree crowns make the correlation
  peak sharp anywhere, and they are gone on the flight day; the kerbs are not.
- **texture**: enough grey-level variation for the correlation to mean anything.

Borders, correlation and the template's border model are computed on contrast-normalised images
(:mod:`.prep`: real orthophotos have faint kerbs beside hard shadows and dark trees); texture on the
orthophoto's own grey levels. The total is the weakest part (each in [0, 1]); :data:`GOOD_SCORE`
and above is a usable landmark. A known street width (CSV, mission, street map) is always the one
the template goes out with; a measured width that disagrees draws a note.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from streetnavd.core.borders import (
    BorderConfig,
    BorderResult,
    TemplateModel,
    angle_diff_rad,
    extract_borders,
    line_from_normal_form,
)
from streetnavd.core.landmark import separate_peak
from streetnavd.core.raster import GeoRaster, crop_north_up
from streetnavd.planning.prep import LocalPatch, cross_structure_m, kerb_lines, kerb_pair, local_patch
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
    # localised: NCC 1 m from the peak (on the normalised images) scoring 1 and 0
    ring_m: float = 1.0
    ring_full: float = 0.75
    ring_zero: float = 0.95
    # localised: kerb-line length across the street in the template (prep.cross_structure_m, m) scoring 0
    # and 1. Measured on the OrthoLoC tiles (tests/unit/test_planning_real.py): the T-junction (waypoint in
    # the mouth) 14.8 m on the map, 8.5 m on the flight day's tile; ten mid-block points on the main road
    # 0 to 2.9 m (median 0) on either; the seed-0 city's junctions 6 to 57 m.
    cross_zero_m: float = 2.0
    cross_full_m: float = 5.0
    cross_context_m: float = 5.0  # ground around the template the line detector sees (lines are clipped to it)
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
    cross_m: float = float("nan")  # kerb-line length across the landmark street in the template
    texture_dn: float = float("nan")
    #: Whether core.borders.TemplateModel on the template's own grey levels (what the matcher builds
    #: today) finds the same kerbs as the rating's model on the normalised template (None: not checked).
    flight_model_agrees: bool | None = None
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


def _correlations(loc: LocalPatch, north_m: float, east_m: float, template: np.ndarray, template_norm: np.ndarray,
                  config: ScoreConfig) -> tuple[float, float]:
    """(second-peak ratio on the orthophoto's grey levels, ring NCC on the normalised images).

    A look-alike is a look-alike in the large: normalisation lifts the fine texture, which tells a
    symmetric avenue crossing from its mirror image on the map itself but not across a map gap (the
    seed-0 city's take-off crossing: second peak 0.80 of the main normalised, 0.90 raw). The peak's
    sharpness is measured normalised: a hard shadow filling a third of the template makes the raw
    correlation fall off slowly in every direction (the OrthoLoC T-junction's centre: 0.87 at 1 m
    raw, 0.71 normalised), and the shadow is not there on the flight day.
    """
    ratio, _ring = correlation_scores(loc.raw, loc.raster, north_m, east_m, template, config)
    _ratio, ring = correlation_scores(loc.norm, loc.raster, north_m, east_m, template_norm, config)
    return ratio, ring


def _local_size_px(config: ScoreConfig) -> int:
    """Side of the normalised patch every part of a score is cropped from (even: the template is a slice)."""
    g = config.template_gsd_m_px
    need = max(config.template_px + 2 * round(config.search_radius_m / g),
               config.template_px + 2 * round((config.search_radius_m / 2 + config.border_margin_m + 1.0) / g),
               config.template_px + 2 * round(config.cross_context_m / g))
    return need + 2 + (need % 2)


def _local(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float, config: ScoreConfig) -> LocalPatch:
    return local_patch(gray, raster, north_m, east_m, _local_size_px(config), config.template_gsd_m_px)


def quick_score(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                config: ScoreConfig = ScoreConfig()) -> float:
    """The cheap part of :func:`score_point` (texture, uniqueness, sharpness): a pre-filter for searches."""
    tpl = crop_north_up(gray, raster, north_m, east_m, config.template_px, config.template_gsd_m_px)
    loc = _local(gray, raster, north_m, east_m, config)
    tpl_norm = crop_north_up(loc.norm, loc.raster, north_m, east_m, config.template_px, config.template_gsd_m_px)
    ratio, ring = _correlations(loc, north_m, east_m, tpl, tpl_norm, config)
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


#: The border search of the ratings (on normalised images): the flight's BorderConfig, with Hough
#: bridging gaps of 2 px (0.4 m) instead of 1 px. A real kerb is a granite gutter or kerb stone line
#: broken every few decimetres by joints, leaves and car shadows; with 1 px gaps Algorithm 1 found the
#: OrthoLoC map's kerbs in 1 to 4 of 9 placements, with 2 px in 5 to 9 (the kerb positions are given,
#: +-1 m, so crossing stripes do not join the search). No polarity check either: a kerb line's two
#: edges (a bright gutter) bound the carriageway either way round.
PLANNING_BORDERS = BorderConfig(hough_max_gap_px=2.0)
PLANNING_POLARITY = None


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
    res = extract_borders(patch, PLANNING_BORDERS, direction_hint_rad=b.angle_rad, width_hint_px=model.width_px,
                          street_polarity=PLANNING_POLARITY, expected_offsets_px=expected, offset_tol_px=1.0 / g)
    if not res.ok or res.border1 is None or res.border2 is None:
        return 0.0
    return min(res.border1.length_px, res.border2.length_px) * g


#: The matcher's model of the raw template agrees with the rating's when within these.
FLIGHT_MODEL_ANGLE_TOL_RAD = math.radians(2.0)
FLIGHT_MODEL_OFFSET_TOL_M = 1.0


def _models_agree(a: TemplateModel, b: TemplateModel) -> bool:
    if not (a.ok and b.ok) or angle_diff_rad(a.borders.angle_rad, b.borders.angle_rad) > FLIGHT_MODEL_ANGLE_TOL_RAD:
        return False
    oa = sorted(a.border_offsets_from_centre_px())
    ob = sorted(b.border_offsets_from_centre_px())
    # Angles are in [0, pi): one near 0 and the other near pi have normals (and offsets) of opposite sign.
    if abs(a.borders.angle_rad - b.borders.angle_rad) > math.pi / 2:
        ob = sorted(-v for v in ob)
    tol = FLIGHT_MODEL_OFFSET_TOL_M / a.gsd_m_px
    return all(abs(x - y) <= tol for x, y in zip(oa, ob, strict=True))


def _build_model(template: np.ndarray, gsd_m_px: float, width_m: float) -> TemplateModel | None:
    """The matcher's own border model of a template (core.borders.TemplateModel), None when it fails."""
    try:
        model = TemplateModel.build(template, gsd_m_px, width_m)
    except ValueError:
        return None
    return model if model.ok else None


def _kerb_model(loc: LocalPatch, north_m: float, east_m: float, template_norm: np.ndarray, config: ScoreConfig,
                angle_rad: float, width_m: float) -> TemplateModel | None:
    """The landmark street's kerbs as a template border model, found from the straight edges over the
    border search area (:func:`~streetnavd.planning.prep.kerb_pair`), not from the template alone:
    in a 20 m template of a real map the longest pair of parallel edges at the street's width is as
    often a shadow edge or a row of parked cars as the kerbs (measured on the OrthoLoC map tile)."""
    g = config.template_gsd_m_px
    size = config.template_px + 2 * round((config.search_radius_m / 2 + config.border_margin_m) / g)
    # Both kerbs inside the template: the matcher's model needs them there.
    pair = kerb_pair(crop_north_up(loc.raw, loc.raster, north_m, east_m, size, g), g, angle_rad, width_m,
                     max_offset_m=config.template_px * g / 2)
    if pair is None:
        return None
    t = config.template_px
    centre = np.array([(t - 1) / 2.0, (t - 1) / 2.0])
    nv = np.array([-math.sin(pair.angle_rad), math.cos(pair.angle_rad)])
    l1, l2 = (line_from_normal_form(pair.angle_rad, float(nv @ centre) + o / g, t, t) for o in pair.offsets_m)
    borders = BorderResult(True, None, l1, l2, pair.angle_rad, pair.width_m / g, polarity=1)
    return TemplateModel(template_norm, g, float(width_m), borders, source="kerb_lines")


def score_point(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                known_width_m: float | None = None, config: ScoreConfig = ScoreConfig(),
                width_source: str = "csv") -> LandmarkScore:
    """Rate ``(north_m, east_m)`` as a landmark; the template and its border model come with the score.

    ``known_width_m`` (from the CSV, the mission or a street map, named by ``width_source``) always
    wins over the measured width: the template goes out with it, and a measured width more than
    :data:`WIDTH_DISAGREE` off it is reported in the notes.
    """
    g = config.template_gsd_m_px
    tpl = crop_north_up(gray, raster, north_m, east_m, config.template_px, g)
    loc = _local(gray, raster, north_m, east_m, config)
    tpl_norm = crop_north_up(loc.norm, loc.raster, north_m, east_m, config.template_px, g)
    notes: list[str] = []
    texture = float(tpl.std())
    ratio, ring = _correlations(loc, north_m, east_m, tpl, tpl_norm, config)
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
    known = known_width_m is not None and math.isfinite(known_width_m) and known_width_m > 0
    if known:
        score.street_width_m, score.width_source = float(known_width_m), width_source
        nearest = min((m for m in measured if m.ok), key=lambda m: abs(m.width_m / known_width_m - 1.0), default=None)
        if nearest is not None and abs(nearest.width_m / known_width_m - 1.0) > WIDTH_DISAGREE:
            notes.append(f"known street width {known_width_m:g} m but measured {nearest.width_m:.1f} m "
                         f"({100 * (nearest.width_m / known_width_m - 1):+.0f}%): check it (the known width is used)")
    # Candidate border models: each street direction measured at the point, with the known width or
    # its measured one.
    candidates: list[tuple[TemplateModel, WidthMeasurement]] = []
    for m in measured:
        width = float(known_width_m) if known else m.width_m
        if not math.isfinite(width):
            continue
        model = _kerb_model(loc, north_m, east_m, tpl_norm, config, m.angle_rad, width)
        if model is not None:
            candidates.append((model, m))
    best: tuple[float, WidthMeasurement, TemplateModel, float, float] | None = None
    for model, m in candidates:
        runs = _kerb_runs_m(loc.norm, loc.raster, north_m, east_m, model, config)
        found = runs > 0
        kerb_m = float(np.median(runs[found])) if found.any() else 0.0
        # How often the borders are found (frames in flight), and how long they are when found.
        borders = min(_ramp(float(found.mean()), config.found_zero, config.found_full),
                      _ramp(kerb_m, config.kerb_zero_m, config.kerb_full_m))
        key = borders + (0.1 if m.confident else 0.0)
        if known and m.ok:
            # Between streets whose kerbs are found alike: the one the known width belongs to.
            key -= 0.1 * min(1.0, abs(m.width_m / known_width_m - 1.0))
        if best is None or key > best[0]:
            best = (key, m, model, kerb_m, borders)
    street_angle = float("nan")
    if best is None:
        if known:
            notes.append(f"no kerb pair {known_width_m:g} m apart at the point: check the width")
        else:
            notes.append("no street with two parallel kerbs at the point")
            if measured and not any(m.ok for m in measured):
                notes.append("no kerb pair in the cross profiles")
        if directions:
            street_angle = directions[0]
    else:
        _key, m, model, kerb_m, borders = best
        comps["borders"] = borders
        score.model = model
        street_angle = score.street_angle_rad = float(model.borders.angle_rad)
        score.kerb_length_m = kerb_m
        score.width_measured_m = m.width_m
        score.width_confident = m.confident
        if not known:
            score.street_width_m, score.width_source = m.width_m, "measured"
            if not m.confident:
                # An unconfirmed width makes Eq. 3's scale unreliable: usable only with a known width.
                comps["width"] = 0.4
                notes.append("street width measured on one side only: give street_width_m in the CSV")
        flight = _build_model(tpl, g, model.street_width_m)
        score.flight_model_agrees = flight is not None and _models_agree(model, flight)
        if not score.flight_model_agrees:
            notes.append("the matcher's own border model of this template (core TemplateModel, raw grey levels) "
                         "takes other edges for the kerbs: in flight it may not find them (issue 17 item 2)")
    if math.isfinite(street_angle):
        ctx = config.template_px + 2 * round(config.cross_context_m / g)
        raw_ctx = crop_north_up(loc.raw, loc.raster, north_m, east_m, ctx, g)
        score.cross_m = cross_structure_m(raw_ctx, g, street_angle, config.template_px * g / 2,
                                          lines=kerb_lines(raw_ctx, g))
        comps["localised"] = min(comps["localised"], _ramp(score.cross_m, config.cross_zero_m, config.cross_full_m))
    for name, low in (("texture", "too little texture"), ("unique", "look-alike street nearby (second NCC peak)"),
                      ("localised", "fix not pinned along the street (no kerbs across it: mid-block, or a "
                                    "flat area)"),
                      ("borders", "kerbs short or broken")):
        if comps[name] < GOOD_SCORE and not (name == "borders" and best is None):
            notes.append(low)
    score.total = float(min(comps.values()))
    return score
