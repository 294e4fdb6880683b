"""A mission file and its templates as one ``mission.upload`` request (the client side).

The mission is validated here first (a bad file never reaches the daemon), then written out in
its canonical form (:func:`streetnavd.mission.mission_to_dict`) with every template renamed to
``landmarks/NN-<waypoint>.<ext>`` and sent inline as base64, so the daemon needs no access to
the user's files and the stored copy is self-contained. The daemon validates it again.
"""

from __future__ import annotations

import base64
import re
from pathlib import Path
from typing import Any

import yaml

from streetnavd.core.mission import Mission, landmark_slots
from streetnavd.mission import landmark_dicts, load_mission, mission_to_dict

#: The name of a mission's street map (mission ``streets``) inside an upload and a stored version.
STREETS_FILE = "streets.json"


def upload_request(path: Path, force: bool = False, push: bool = False) -> tuple[Mission, dict[str, Any]]:
    """Load ``path`` (raises the usual field-path errors) and the request that uploads it."""
    mission = load_mission(path)
    data = mission_to_dict(mission)
    templates: dict[str, str] = {}
    for i, ((label, lm), item) in enumerate(zip(landmark_slots(mission), landmark_dicts(data), strict=True)):
        suffix = lm.template_path.suffix.lower()
        if not re.fullmatch(r"\.[a-z0-9]{1,5}", suffix):
            suffix = ".img"
        stem = re.sub(r"[^A-Za-z0-9_-]+", "_", label)[:40] or "wp"
        rel = f"landmarks/{i:02d}-{stem}{suffix}"
        item["template"] = rel
        templates[rel] = base64.b64encode(lm.template_path.read_bytes()).decode("ascii")
    if mission.streets_path is not None:  # the street map travels with the mission too
        data["streets"] = STREETS_FILE
        templates[STREETS_FILE] = base64.b64encode(mission.streets_path.read_bytes()).decode("ascii")
    request = {"cmd": "mission.upload", "name": str(path), "yaml": yaml.safe_dump(data, sort_keys=False),
               "templates": templates, "force": bool(force), "push": bool(push)}
    return mission, request


def path_request(path: Path, force: bool = False, push: bool = False) -> tuple[Mission, dict[str, Any]]:
    """Validate ``path`` here and ask the daemon to read it itself (it must be able to)."""
    mission = load_mission(path)
    return mission, {"cmd": "mission.upload", "path": str(path.resolve()), "force": bool(force), "push": bool(push)}
