"""The uploaded mission in the daemon's state directory, stored atomically (issue 6.3).

Layout under ``state_dir``::

    mission.yaml                     the stored mission: what `streetnavd run` loads when no
                                     --mission / mission: is given; its templates are
                                     missions/<version>/landmarks/*
    missions/<version>/mission.yaml  one upload, self-contained (templates beside it)
    missions/<version>/landmarks/*   the templates, byte for byte as uploaded
    .mission.lock                    flock: one commit at a time (threads and processes)

A mission is a YAML file plus template files, so no single rename can replace all of it. Each
upload therefore gets a new version directory that nobody reads until ``mission.yaml`` names it;
the rename of ``mission.yaml`` is the commit. A reader sees the old mission with the old
templates or the new one with the new templates, never a mix; a failed or refused upload leaves
``mission.yaml`` and the directories it names untouched. Every file and directory is fsynced
before the rename and the state directory after it, so a power cut keeps one whole mission.

Everything stored is validated with :func:`streetnavd.mission.load_mission` from the bytes as
stored, whatever the client says it checked.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from streetnavd.core.mission import Mission, landmark_slots
from streetnavd.errors import InputError
from streetnavd.mission import landmark_dicts, load_mission, mission_to_dict
from streetnavd.onboard.control.bundle import STREETS_FILE
from streetnavd.onboard.control.protocol import (
    BAD_REQUEST,
    INVALID_MISSION,
    MAX_MISSION_YAML_BYTES,
    MAX_TEMPLATE_BYTES,
    MAX_TEMPLATES_TOTAL_BYTES,
    TOO_LARGE,
    ProtocolError,
)

MISSION_FILE = "mission.yaml"
VERSIONS_DIR = "missions"
LOCK_FILE = ".mission.lock"
_STAGING_PREFIX = ".staging-"
_HEADER_RE = re.compile(r"^# streetnavd stored mission: version ([0-9A-Za-z-]+)")
_PART_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,99}$")
_STALE_STAGING_S = 3600.0


@dataclass(frozen=True)
class StoredMission:
    mission: Mission  # as loaded back from the stored bytes
    version: str
    path: Path  # <state_dir>/mission.yaml


def safe_relative_path(key: object) -> PurePosixPath:
    """A template name from a request as a path that stays inside the upload (no ``..``, no ``/x``)."""
    if not isinstance(key, str) or not key or len(key) > 255:
        raise ProtocolError(BAD_REQUEST, f"template names must be non-empty strings, got {key!r}")
    p = PurePosixPath(key)
    parts = p.parts
    if p.is_absolute() or not parts or len(parts) > 4 or not all(_PART_RE.match(s) for s in parts):
        raise ProtocolError(BAD_REQUEST, f"template name {key!r} must be a relative path of plain names "
                                         "(letters, digits, . _ -; no '..', at most 4 levels)")
    if parts == (MISSION_FILE,):
        raise ProtocolError(BAD_REQUEST, f"template name {key!r} collides with the mission file")
    return p


class MissionStore:
    """The stored mission of one state directory."""

    def __init__(self, state_dir: Path):
        self.state_dir = Path(state_dir)

    @property
    def mission_path(self) -> Path:
        return self.state_dir / MISSION_FILE

    @property
    def versions_dir(self) -> Path:
        return self.state_dir / VERSIONS_DIR

    # ------------------------------------------------------------------ reading

    def current_version(self) -> str | None:
        """The version named by ``mission.yaml``'s header, or ``None`` (no stored mission)."""
        try:
            with self.mission_path.open(encoding="utf-8") as fh:
                first = fh.readline()
        except OSError:
            return None
        m = _HEADER_RE.match(first)
        return m.group(1) if m else None

    def load(self) -> StoredMission | None:
        version = self.current_version()
        if version is None:
            return None
        return StoredMission(load_mission(self.mission_path), version, self.mission_path)

    # ------------------------------------------------------------------ uploads

    def store_upload(self, yaml_text: str, templates: Mapping[str, bytes], name: str) -> StoredMission:
        """Validate an inline upload (mission text + templates by relative name) and commit it."""
        with self.staged(yaml_text, templates, name) as mission:
            return self.commit(mission, name)

    def store_path(self, path: Path) -> StoredMission:
        """Validate a mission file the daemon can read (templates beside it) and commit a copy."""
        try:
            mission = load_mission(path)
        except InputError as exc:
            raise ProtocolError(INVALID_MISSION, str(exc)) from None
        return self.commit(mission, str(path))

    @contextlib.contextmanager
    def staged(self, yaml_text: str, templates: Mapping[str, bytes], name: str) -> Iterator[Mission]:
        """Write an inline upload to a private staging directory and validate it there."""
        if not isinstance(yaml_text, str):
            raise ProtocolError(BAD_REQUEST, "mission.upload: 'yaml' must be the mission text")
        raw = yaml_text.encode("utf-8")
        if len(raw) > MAX_MISSION_YAML_BYTES:
            raise ProtocolError(TOO_LARGE, f"mission text is {len(raw)} bytes; the limit is {MAX_MISSION_YAML_BYTES}")
        _check_sizes(templates.values())
        rel_paths = {safe_relative_path(k): v for k, v in templates.items()}
        _check_template_refs(yaml_text, name)
        self.versions_dir.mkdir(parents=True, exist_ok=True)
        staging = self.versions_dir / f"{_STAGING_PREFIX}{secrets.token_hex(8)}"
        staging.mkdir(mode=0o750)
        try:
            mission_file = staging / MISSION_FILE
            _write_new(mission_file, raw)
            for rel, data in rel_paths.items():
                target = staging.joinpath(*rel.parts)
                target.parent.mkdir(parents=True, exist_ok=True)
                _write_new(target, data)
            try:
                mission = load_mission(mission_file)
            except InputError as exc:
                raise ProtocolError(INVALID_MISSION, _relabel(str(exc), staging, name)) from None
            used = set()
            wp_index = {w.name: i for i, w in enumerate(mission.waypoints)}
            for label, lm in landmark_slots(mission):
                tp = lm.template_path.resolve()
                if not tp.is_relative_to(staging.resolve()):
                    where = "start" if mission.start_landmark is lm else f"waypoints[{wp_index[label]}]"
                    raise ProtocolError(INVALID_MISSION,
                                        f"{name}: {where}.landmark.template: {tp} is not part of the upload "
                                        "(send every template with the mission)")
                used.add(tp)
            if mission.streets_path is not None:
                sp = mission.streets_path.resolve()
                if not sp.is_relative_to(staging.resolve()):
                    raise ProtocolError(INVALID_MISSION, f"{name}: streets: {sp} is not part of the upload "
                                                         "(send the street map with the mission)")
                used.add(sp)
            unused = sorted(str(r) for r in rel_paths if staging.joinpath(*r.parts).resolve() not in used)
            if unused:
                raise ProtocolError(INVALID_MISSION, f"{name}: templates not used by any waypoint: {', '.join(unused)}")
            yield mission
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def commit(self, mission: Mission, name: str) -> StoredMission:
        """Copy a validated mission and its templates into a new version and make it the stored one."""
        templates = []
        for label, lm in landmark_slots(mission):
            try:
                templates.append(lm.template_path.read_bytes())
            except OSError as exc:
                raise ProtocolError(INVALID_MISSION, f"{name}: cannot read template of {label}: {exc}") from None
        streets = None
        if mission.streets_path is not None:
            try:
                streets = mission.streets_path.read_bytes()
            except OSError as exc:
                raise ProtocolError(INVALID_MISSION, f"{name}: cannot read the street map: {exc}") from None
        _check_sizes(templates + ([streets] if streets is not None else []))
        with self._locked():
            previous = self.current_version()
            version = f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{secrets.token_hex(4)}"
            vdir = self.versions_dir / version
            tmp_pointer: Path | None = None
            try:
                vdir.mkdir(parents=True, mode=0o750)
                rel_templates = self._write_version(vdir, mission, templates, name, version, streets)
                pointer = self._dump(mission, [f"{VERSIONS_DIR}/{version}/{r}" for r in rel_templates], name, version,
                                     None if streets is None else f"{VERSIONS_DIR}/{version}/{STREETS_FILE}")
                tmp_pointer = self.state_dir / f".{MISSION_FILE}.{secrets.token_hex(6)}"
                _write_new(tmp_pointer, pointer.encode("utf-8"))
                try:  # the exact bytes that will be loaded at the next start
                    stored = load_mission(tmp_pointer)
                except InputError as exc:
                    raise ProtocolError(INVALID_MISSION, _relabel(str(exc), self.state_dir, name)) from None
                os.replace(tmp_pointer, self.mission_path)
                tmp_pointer = None
                _fsync_dir(self.state_dir)
            except BaseException:
                if tmp_pointer is not None:
                    tmp_pointer.unlink(missing_ok=True)
                shutil.rmtree(vdir, ignore_errors=True)
                raise
            self._prune(keep={version, previous})
        return StoredMission(replace(stored, source=self.mission_path), version, self.mission_path)

    # ------------------------------------------------------------------ internals

    def _write_version(self, vdir: Path, mission: Mission, templates: list[bytes], name: str,
                       version: str, streets: bytes | None = None) -> list[str]:
        rel_templates: list[str] = []
        if templates:
            (vdir / "landmarks").mkdir(mode=0o750)
        for i, ((label, lm), data) in enumerate(zip(landmark_slots(mission), templates, strict=True)):
            suffix = lm.template_path.suffix.lower()
            if not re.fullmatch(r"\.[a-z0-9]{1,5}", suffix):
                suffix = ".img"
            stem = re.sub(r"[^A-Za-z0-9_-]+", "_", label)[:40] or "wp"
            rel = f"landmarks/{i:02d}-{stem}{suffix}"
            _write_new(vdir / rel, data)
            rel_templates.append(rel)
        if templates:
            _fsync_dir(vdir / "landmarks")
        if streets is not None:
            _write_new(vdir / STREETS_FILE, streets)
        _write_new(vdir / MISSION_FILE, self._dump(mission, rel_templates, name, version,
                                                   None if streets is None else STREETS_FILE).encode("utf-8"))
        _fsync_dir(vdir)
        _fsync_dir(self.versions_dir)
        return rel_templates

    @staticmethod
    def _dump(mission: Mission, template_paths: list[str], name: str, version: str,
              streets_path: str | None = None) -> str:
        data = mission_to_dict(mission)
        for item, path in zip(landmark_dicts(data), template_paths, strict=True):
            item["template"] = path
        if streets_path is not None:
            data["streets"] = streets_path
        origin = re.sub(r"[\x00-\x1f\x7f]+", " ", name)[:200]
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        header = f"# streetnavd stored mission: version {version}, stored {stamp}, uploaded from {origin}\n"
        return header + yaml.safe_dump(data, sort_keys=False)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.versions_dir.mkdir(exist_ok=True)
        fd = os.open(self.state_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # releases the lock

    def _prune(self, keep: set[str | None]) -> None:
        """Drop versions other than the stored one and the one before it; stale staging leftovers."""
        now = time.time()
        for entry in self.versions_dir.iterdir():
            if entry.name.startswith(_STAGING_PREFIX):
                with contextlib.suppress(OSError):
                    if now - entry.stat().st_mtime > _STALE_STAGING_S:  # a crash mid-upload
                        shutil.rmtree(entry, ignore_errors=True)
                continue
            if entry.name not in keep and entry.is_dir():
                shutil.rmtree(entry, ignore_errors=True)


def _check_template_refs(yaml_text: str, name: str) -> None:
    """Refuse template references that leave the upload before anything reads them.

    ``load_mission`` would open whatever path the YAML names; an inline upload must not make the
    daemon probe files outside it. Structure errors are left to ``load_mission``'s messages.
    """
    try:
        data = yaml.safe_load(yaml_text)
    except yaml.YAMLError:
        return
    if not isinstance(data, dict):
        return

    def inside(ref: Any, field: str, what: str) -> None:
        if isinstance(ref, str):
            try:
                safe_relative_path(ref)
            except ProtocolError as exc:
                raise ProtocolError(INVALID_MISSION, f"{name}: {field}: {exc.message}; send {what} with the mission"
                                    ) from None

    wps = data.get("waypoints")
    for i, wp in enumerate(wps if isinstance(wps, list) else []):
        lm = wp.get("landmark") if isinstance(wp, dict) else None
        inside(lm.get("template") if isinstance(lm, dict) else None, f"waypoints[{i}].landmark.template",
               "every template")
    inside(data.get("streets"), "streets", "the street map")


def _check_sizes(blobs) -> None:
    total = 0
    for data in blobs:
        if not isinstance(data, bytes):
            raise ProtocolError(BAD_REQUEST, "template contents must be bytes")
        if len(data) > MAX_TEMPLATE_BYTES:
            raise ProtocolError(TOO_LARGE, f"a template is {len(data)} bytes; the limit is {MAX_TEMPLATE_BYTES}")
        total += len(data)
    if total > MAX_TEMPLATES_TOTAL_BYTES:
        raise ProtocolError(TOO_LARGE, f"templates total {total} bytes; the limit is {MAX_TEMPLATES_TOTAL_BYTES}")


def _relabel(message: str, private_dir: Path, name: str) -> str:
    """Error messages name the uploaded file, not the daemon's private staging paths."""
    staged = str(private_dir / MISSION_FILE)
    message = message.replace(staged, name)
    message = re.sub(re.escape(str(private_dir)) + r"/\.mission\.yaml\.[0-9a-f]+", name, message)
    return message.replace(str(private_dir) + os.sep, "")


def _write_new(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o640)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
