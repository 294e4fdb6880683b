"""``streetnavd landmark make`` on a PNG orthophoto with a WPS.csv: files, mission, exit status, messages."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from streetnavd.cli import main
from streetnavd.core.raster import crop_north_up
from streetnavd.mission import load_mission
from tests.unit.planning_scenes import street_scene


@pytest.fixture(scope="module")
def ortho_png(tmp_path_factory) -> tuple[Path, tuple[float, float], object, np.ndarray]:
    img, raster = street_scene(seed=1)
    d = tmp_path_factory.mktemp("ortho")
    cv2.imwrite(str(d / "o.png"), img)
    col0, row0 = (float(v) for v in raster.to_pixel(0.0, 0.0))
    return d / "o.png", (col0, row0), raster, img


def _make(tmp_path: Path, ortho_png, csv_text: str, *extra: str) -> int:
    path, (col0, row0), raster, _img = ortho_png
    (tmp_path / "wps.csv").write_text(csv_text)
    return main(["landmark", "make", str(path), "--gsd-m-px", str(raster.gsd_m_px), "--origin-px",
                 f"{col0!r},{row0!r}", "--waypoints", str(tmp_path / "wps.csv"), "--out", str(tmp_path / "out"),
                 *extra])


def test_good_and_bad_waypoints(tmp_path: Path, ortho_png, capsys):
    _path, _o, raster, img = ortho_png
    status = _make(tmp_path, ortho_png, "name,north_m,east_m,street_width_m\njunction,0,0,9\nroof,25,-25,\n")
    out, err = capsys.readouterr()
    assert status == 1  # one waypoint did not get a landmark
    mission = load_mission(tmp_path / "out" / "mission.yaml")
    assert [w.name for w in mission.waypoints] == ["junction", "roof"]
    lm = mission.waypoints[0].landmark
    assert lm is not None and mission.waypoints[1].landmark is None
    assert lm.street_width_m == 9.0 and lm.gsd_m_px == 0.2 and lm.template.shape == (100, 100)
    # The template is the north-up crop at the waypoint, as the scenario builder makes it.
    want = crop_north_up(img, raster, 0.0, 0.0, 100, 0.2)
    assert np.abs(lm.template.astype(int) - want.astype(int)).max() <= 1
    assert "roof: score" in out and "VO only" in out
    # The roof rows' straight edges may pass for a short kerb pair: either way the note says why.
    assert "no street with two parallel kerbs" in err or "kerbs short or broken" in err
    preview = cv2.imread(str(tmp_path / "out" / "preview.png"))
    assert preview is not None and preview.shape[0] > 100
    assert main(["mission", "validate", str(tmp_path / "out" / "mission.yaml")]) == 0


def test_all_good_exits_zero_and_warns_on_a_wrong_width(tmp_path: Path, ortho_png, capsys):
    status = _make(tmp_path, ortho_png, "name,north_m,east_m,street_width_m\nj,0,0,16\n", "--min-score", "0.0")
    err = capsys.readouterr().err
    assert status == 0
    assert "known street width 16 m but measured" in err
    # The known width wins: it is the one the landmark goes out with.
    assert load_mission(tmp_path / "out" / "mission.yaml").waypoints[0].landmark.street_width_m == 16.0


@pytest.mark.parametrize(("csv_text", "extra", "message"), [
    ("name,north_m,east_m\nfar,500,0\n", (), r"wps\.csv: line 2: waypoint far \(N 500\.0, E 0\.0\) is not inside"),
    ("name,north_m,east_m\nA,x,0\n", (), r"wps\.csv: line 2: column north_m: not a number"),
    ("name,north_m,east_m\nA,0,0\n", ("--count", "2"), r"--path and --count only go with --auto"),
])
def test_input_errors_exit_2(tmp_path: Path, ortho_png, capsys, csv_text, extra, message):
    import re

    assert _make(tmp_path, ortho_png, csv_text, *extra) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err


def test_png_needs_a_gsd(tmp_path: Path, ortho_png, capsys):
    path = ortho_png[0]
    (tmp_path / "wps.csv").write_text("name,north_m,east_m\nA,0,0\n")
    assert main(["landmark", "make", str(path), "--waypoints", str(tmp_path / "wps.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    assert "needs --gsd-m-px" in capsys.readouterr().err


def test_world_writes_an_orthophoto_landmark_make_reads(tmp_path: Path, world0):
    """``world``'s orthophoto.png + .json put the city's pixels where its raster says (no scenario needed)."""
    from streetnavd.planning.ortho_export import write_world_orthophoto
    from streetnavd.planning.orthophoto import load_orthophoto

    written = write_world_orthophoto(world0, None, tmp_path)
    meta = json.loads((tmp_path / "orthophoto.json").read_text())
    ortho = load_orthophoto(tmp_path / "orthophoto.png", gsd_m_px=meta["gsd_m_px"], origin_px=tuple(meta["origin_px"]))
    assert written.files[0] == tmp_path / "orthophoto.png"
    want = world0.raster_level(1)
    assert (ortho.raster.north0_m, ortho.raster.east0_m, ortho.raster.gsd_m_px) == pytest.approx(
        (want.north0_m, want.east0_m, want.gsd_m_px))
    # A template cropped from the written file equals one cropped from the world itself.
    inter = world0.intersections[len(world0.intersections) // 2]
    a = crop_north_up(ortho.gray, ortho.raster, inter.north_m, inter.east_m, 100, 0.2)
    b = crop_north_up(world0.gray_level(1), want, inter.north_m, inter.east_m, 100, 0.2)
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 1.0
