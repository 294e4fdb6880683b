"""The stored mission (streetnavd.onboard.control.store): atomic, validated from the stored bytes, never a mix.

Real files in a temporary state directory; missions with real PNG templates.
"""

from __future__ import annotations

import base64
import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from streetnavd.core.mission import Mission
from streetnavd.mission import load_mission, mission_to_dict
from streetnavd.onboard.control.bundle import upload_request
from streetnavd.onboard.control.protocol import MAX_TEMPLATE_BYTES, ProtocolError
from streetnavd.onboard.control.store import MissionStore

ORIGIN = "origin: {lat_deg: 56.469, lon_deg: 84.948, alt_m: 120.0}\n"


def write_mission_dir(folder: Path, name: str, seed: int, n_waypoints: int = 3, origin: bool = True) -> Path:
    """A mission file with ``n_waypoints`` landmark waypoints and seeded random templates beside it."""
    rng = np.random.default_rng(seed)
    (folder / "landmarks").mkdir(parents=True, exist_ok=True)
    lines = [f"name: {name}\n", ORIGIN if origin else "", "altitude_m: 80.0\n", "waypoints:\n"]
    for i in range(n_waypoints):
        img = rng.integers(0, 256, size=(48 + 8 * i, 64), dtype=np.uint8)
        cv2.imwrite(str(folder / "landmarks" / f"wp{i}.png"), cv2.GaussianBlur(img, (5, 5), 1.0))
        lines.append(f"  - name: wp{i}\n    north_m: {10.0 * (i + 1) + seed}\n    east_m: {5.0 * i - seed}\n"
                     f"    landmark: {{template: landmarks/wp{i}.png, gsd_m_px: 0.2, street_width_m: {8 + i}}}\n")
    path = folder / "mission.yaml"
    path.write_text("".join(lines))
    return path


def inline(path: Path) -> tuple[str, dict[str, bytes], str]:
    _, req = upload_request(path)
    return req["yaml"], {k: base64.b64decode(v) for k, v in req["templates"].items()}, req["name"]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def fingerprint(m: Mission) -> tuple:
    """Everything a mission says, templates as pixels; template file locations left out."""
    d = mission_to_dict(m)
    for wp in d["waypoints"]:
        if "landmark" in wp:
            wp["landmark"].pop("template")
    pixels = tuple(wp.landmark.template.tobytes() for wp in m.waypoints if wp.landmark is not None)
    return repr(d), pixels


def template_files(m: Mission) -> list[bytes]:
    return [wp.landmark.template_path.read_bytes() for wp in m.waypoints if wp.landmark is not None]


def test_an_upload_is_stored_self_contained_and_loads_back_as_the_same_mission(tmp_path):
    src = write_mission_dir(tmp_path / "src", "alpha", seed=1)
    store = MissionStore(tmp_path / "state")
    stored = store.store_upload(*inline(src))
    original = load_mission(src)
    assert stored.path == tmp_path / "state" / "mission.yaml"
    assert store.current_version() == stored.version
    assert fingerprint(load_mission(stored.path)) == fingerprint(original) == fingerprint(stored.mission)
    # Byte for byte the uploaded templates, inside the state directory.
    assert template_files(load_mission(stored.path)) == template_files(original)
    for wp in load_mission(stored.path).waypoints:
        assert wp.landmark.template_path.is_relative_to((tmp_path / "state").resolve())
    # The version directory is a mission on its own.
    vdir = tmp_path / "state" / "missions" / stored.version
    assert fingerprint(load_mission(vdir / "mission.yaml")) == fingerprint(original)
    assert not [p for p in (tmp_path / "state").rglob("*") if ".staging-" in str(p) or ".mission.yaml." in p.name]


@pytest.mark.parametrize(("mutate", "code", "words"), [
    (lambda y, t: (y.replace("gsd_m_px: 0.2", "gsd_m_px: -0.2", 1), t), "invalid_mission",
     ["waypoints[0].landmark.gsd_m_px", "must be positive"]),
    (lambda y, t: (y, {**t, next(iter(t)): b"\x89PNG not really"}), "invalid_mission", ["not a readable image"]),
    (lambda y, t: (y, dict(list(t.items())[1:])), "invalid_mission", ["template file not found"]),
    (lambda y, t: (y, {**t, "extra.png": next(iter(t.values()))}), "invalid_mission", ["not used by any waypoint"]),
    (lambda y, t: (y, {"../escape.png": b"x", **t}), "bad_request", ["../escape.png"]),
    (lambda y, t: (y, {**t, next(iter(t)): b"\0" * (MAX_TEMPLATE_BYTES + 1)}), "too_large", ["limit"]),
    (lambda y, t: ("name: [unclosed\n", t), "invalid_mission", ["not valid YAML"]),
    (lambda y, t: (y.replace("landmarks/00-wp0.png", "/etc/hostname", 1), t), "invalid_mission",
     ["waypoints[0].landmark.template", "send every template"]),
    (lambda y, t: (y.replace("landmarks/01-wp1.png", "../state/x.png", 1), t), "invalid_mission",
     ["waypoints[1].landmark.template", "'../state/x.png'"]),
], ids=["bad-field", "corrupt-png", "missing-template", "unused-template", "escaping-name", "too-large",
        "bad-yaml", "outside-template", "escaping-template"])
def test_a_bad_upload_is_refused_with_the_reason_and_leaves_the_stored_mission_byte_identical(
        tmp_path, mutate, code, words):
    store = MissionStore(tmp_path / "state")
    store.store_upload(*inline(write_mission_dir(tmp_path / "good", "good", seed=2)))
    before = snapshot(tmp_path / "state")
    text, templates, name = inline(write_mission_dir(tmp_path / "next", "next", seed=3))
    text, templates = mutate(text, templates)
    with pytest.raises(ProtocolError) as err:
        store.store_upload(text, templates, name)
    assert err.value.code == code
    for w in words:
        assert w in err.value.message
    assert ".staging-" not in err.value.message  # the reason names the upload, not the daemon's scratch space
    assert snapshot(tmp_path / "state") == before
    assert not list((tmp_path / "state" / "missions").glob(".staging-*"))


def test_a_mission_file_the_daemon_can_read_is_copied_in_with_its_templates(tmp_path):
    src = write_mission_dir(tmp_path / "src", "by-path", seed=4)
    store = MissionStore(tmp_path / "state")
    stored = store.store_path(src)
    assert fingerprint(store.load().mission) == fingerprint(load_mission(src))
    for f in (tmp_path / "src" / "landmarks").iterdir():
        f.write_bytes(b"changed after the upload")  # the stored copy does not depend on the source
    assert fingerprint(load_mission(stored.path)) == fingerprint(stored.mission)
    with pytest.raises(ProtocolError) as err:
        store.store_path(tmp_path / "src" / "missing.yaml")
    assert err.value.code == "invalid_mission" and "no such file" in err.value.message


def test_only_the_stored_version_and_the_one_before_it_are_kept(tmp_path):
    store = MissionStore(tmp_path / "state")
    versions = [store.store_upload(*inline(write_mission_dir(tmp_path / f"m{i}", f"m{i}", seed=i))).version
                for i in range(4)]
    kept = sorted(p.name for p in (tmp_path / "state" / "missions").iterdir())
    assert kept == sorted(versions[-2:])
    assert store.current_version() == versions[-1]


@pytest.mark.slow
def test_concurrent_uploads_leave_one_whole_mission_never_a_mix(tmp_path):
    """Six threads store two different missions 36 times while two readers keep loading the stored one."""
    sources = [write_mission_dir(tmp_path / "a", "alpha", seed=10, n_waypoints=3),
               write_mission_dir(tmp_path / "b", "bravo", seed=20, n_waypoints=4)]
    payloads = [inline(p) for p in sources]
    expected = [fingerprint(load_mission(p)) for p in sources]
    expected_files = [template_files(load_mission(p)) for p in sources]
    assert expected[0] != expected[1]
    store = MissionStore(tmp_path / "state")
    store.store_upload(*payloads[0])
    stop = threading.Event()
    seen: list[int] = []
    bad: list[str] = []
    errors: list[BaseException] = []

    def reader() -> None:
        while not stop.is_set():
            try:
                m = load_mission(store.mission_path)
                files = template_files(m)
            except Exception as exc:  # a template pruned under a reader that loaded the old pointer
                if "not found" not in str(exc) and "No such file" not in str(exc):
                    bad.append(repr(exc))
                continue
            fp = fingerprint(m)
            if fp not in expected:
                bad.append(f"a mix: {m.name} with {len(m.waypoints)} waypoints")
            elif files != expected_files[expected.index(fp)]:
                bad.append(f"{m.name}: template files differ from the upload")
            else:
                seen.append(expected.index(fp))

    def writer(k: int) -> None:
        try:
            for i in range(6):
                store.store_upload(*payloads[(k + i) % 2])
        except BaseException as exc:
            errors.append(exc)

    readers = [threading.Thread(target=reader) for _ in range(2)]
    writers = [threading.Thread(target=writer, args=(k,)) for k in range(6)]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join(timeout=120)
    stop.set()
    for t in readers:
        t.join(timeout=10)
    assert errors == []
    assert bad == []
    assert set(seen) == {0, 1}  # the reader did see both missions come and go
    final = load_mission(store.mission_path)
    assert fingerprint(final) in expected
    assert template_files(final) == expected_files[expected.index(fingerprint(final))]
    state = tmp_path / "state"
    assert len(list((state / "missions").iterdir())) <= 2
    assert not [p.name for p in state.iterdir() if p.name.startswith(".mission.yaml.")]


def test_the_take_off_template_travels_with_the_upload(tmp_path):
    src = write_mission_dir(tmp_path / "src", "with-start", seed=4)
    start_png = cv2.GaussianBlur(np.random.default_rng(9).integers(0, 256, (80, 80), dtype=np.uint8), (5, 5), 1.0)
    cv2.imwrite(str(tmp_path / "src" / "landmarks" / "start.png"), start_png)
    text = src.read_text().replace(
        "altitude_m: 80.0\n", "altitude_m: 80.0\nstart: {north_m: 0.0, east_m: 0.0, yaw_deg: 10.0, landmark: "
        "{template: landmarks/start.png, gsd_m_px: 0.2, street_width_m: 14.0}}\n")
    src.write_text(text)
    store = MissionStore(tmp_path / "state")
    stored = load_mission(store.store_upload(*inline(src)).path)
    assert stored.start_landmark is not None
    assert stored.start_landmark.template_path.is_relative_to((tmp_path / "state").resolve())
    assert np.array_equal(stored.start_landmark.template, start_png)
    assert stored.start_landmark.street_width_m == 14.0
    assert template_files(stored) == template_files(load_mission(src))


def test_the_street_map_travels_with_the_upload_and_is_kept_with_the_version(tmp_path):
    src = write_mission_dir(tmp_path / "src", "with-streets", seed=5)
    streets = {"streets": [{"name": "A1", "north0_m": -50.0, "east0_m": 0.0, "north1_m": 150.0, "east1_m": 0.0,
                            "width_m": 12.0}], "intersections": []}
    (tmp_path / "src" / "streets.json").write_text(json.dumps(streets))
    src.write_text("streets: streets.json\n" + src.read_text())
    store = MissionStore(tmp_path / "state")
    stored = store.store_upload(*inline(src))
    (tmp_path / "src" / "streets.json").unlink()  # the stored copy does not depend on the user's file
    again = load_mission(stored.path)
    assert again.streets_path.is_relative_to((tmp_path / "state").resolve())
    assert [s.name for s in again.street_map.segments] == ["A1"]
    # A mission the daemon reads itself is copied in with its street map as well.
    (tmp_path / "src" / "streets.json").write_text(json.dumps(streets))
    by_path = load_mission(store.store_path(src).path)
    assert by_path.streets_path.is_relative_to((tmp_path / "state").resolve())
    assert by_path.street_map.segments == again.street_map.segments


def test_a_street_map_outside_the_upload_is_refused(tmp_path):
    src = write_mission_dir(tmp_path / "src", "escape", seed=6)
    yaml_text, templates, name = inline(src)
    with pytest.raises(ProtocolError, match="streets"):
        MissionStore(tmp_path / "state").store_upload("streets: ../../etc/streets.json\n" + yaml_text, templates, name)
