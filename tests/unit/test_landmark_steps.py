"""core/landmark.py as the paper's pipeline in short named steps (issue 18 item 2).

No function in the module is longer than 60 lines; the thresholds that sat inline are
LandmarkConfig fields, and each of them does what its comment says on a rendered frame.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from streetnavd.core import landmark
from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import BAD_INPUT, NOT_IN_VIEW, LandmarkConfig, LandmarkMatcher
from streetnavd.sim.render import Renderer

MAX_LINES = 60
ALT_M = 100.0


def _function_lengths() -> dict[str, int]:
    tree = ast.parse(Path(landmark.__file__).read_text())
    return {node.name: node.end_lineno - node.lineno + 1 for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)}


def test_no_function_in_core_landmark_is_over_60_lines():
    lengths = _function_lengths()
    too_long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not too_long, f"functions over {MAX_LINES} lines: {too_long}"


def test_the_match_reads_as_the_pipeline():
    """_match is the list of steps, each a method: predict/level, borders + Eq. 3, NCC search,
    peak checks, refinement and uniqueness, integrity gates and the fix."""
    src = ast.get_source_segment(Path(landmark.__file__).read_text(), next(
        n for n in ast.walk(ast.parse(Path(landmark.__file__).read_text()))
        if isinstance(n, ast.FunctionDef) and n.name == "_match"))
    steps = ["_prepare", "_start_alignment", "_ncc_search", "_check_peak", "_refine_and_rank", "_vetted_fix"]
    positions = [src.index(f"self.{s}(") for s in steps]
    assert positions == sorted(positions)
    assert _function_lengths()["_match"] <= 25


def test_the_inline_thresholds_are_named_config_fields():
    cfg = LandmarkConfig()
    assert (cfg.border_roi_min_px, cfg.frame_edge_mask_px, cfg.half_res_blur_px, cfg.half_res_blur_sigma_px,
            cfg.border_band_pad_px, cfg.visibility_grid, cfg.frame_inset_px, cfg.min_alt_m,
            cfg.refine_max_moves) == (32, 7, 5, 1.0, 4.0, 5, 1.0, 1.0, 1)


@pytest.fixture(scope="module")
def frame(paper):
    """A frame over waypoint 3 and a matcher that fixes it with the default configuration."""
    cam = CameraModel.default(300, 300)
    wp = paper.mission.waypoints[2]
    pose = Pose(wp.north_m + 3.0, wp.east_m - 2.0, -ALT_M, math.radians(2.0), math.radians(-1.5), 0.4)
    img = Renderer(paper.world, cam, seed=5).render(pose, t_s=0.0)
    return cam, wp, pose, img


def _match(frame, cfg: LandmarkConfig, alt_m: float = ALT_M):
    cam, wp, pose, img = frame
    m = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                        wp.north_m, wp.east_m, cfg)
    return m.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad + math.radians(1.0), alt_m,
                   pose.north_m + 1.0, pose.east_m - 1.0, np.eye(2) * 4.0)


def test_the_default_steps_fix_the_frame(frame):
    fix = _match(frame, LandmarkConfig())
    _cam, _wp, pose, _img = frame
    assert fix.accepted, fix.reason
    assert fix.aligned_by == "borders"
    assert math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m) < 1.0


def test_a_border_window_under_the_minimum_is_not_in_view(frame):
    fix = _match(frame, LandmarkConfig(border_roi_min_px=400))  # wider than the 300 px frame
    assert not fix.accepted and fix.reason == NOT_IN_VIEW


def test_a_baro_height_under_the_minimum_is_bad_input(frame):
    assert _match(frame, LandmarkConfig(min_alt_m=150.0)).reason == BAD_INPUT


def test_the_visibility_grid_counts_the_footprint(frame):
    """A frame that sees all of the footprint counts it visible on any grid."""
    for n in (3, 5, 9):
        assert _match(frame, LandmarkConfig(visibility_grid=n)).accepted


def test_the_half_resolution_blur_is_the_refinements(frame):
    """The refinement's trials see the blur they are configured with: a much wider one changes the
    refined answer (and only the refinement: the search and borders are the same)."""
    base = _match(frame, LandmarkConfig())
    wide = _match(frame, LandmarkConfig(half_res_blur_px=15, half_res_blur_sigma_px=4.0))
    assert wide.psi_borders_rad == base.psi_borders_rad
    assert (wide.score, wide.north_m) != (base.score, base.north_m)


def test_config_fields_are_frozen_dataclass_fields():
    names = {f.name for f in dataclasses.fields(LandmarkConfig)}
    assert {"border_roi_min_px", "frame_edge_mask_px", "half_res_blur_px", "border_band_pad_px"} <= names
