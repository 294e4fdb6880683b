"""A street map for ``landmark make --auto --streets FILE`` (file I/O + plain data).

The format is the ``streets.json`` that ``streetnavd world`` writes (NED metres of the orthophoto's
frame): ``{"streets": [{"name", "north0_m", "east0_m", "north1_m", "east1_m", "width_m"}, ...],
"intersections": [{"name", "north_m", "east_m", "streets": [names]}, ...]}``; other keys are
ignored. Real street maps (e.g. OpenStreetMap centre lines with their ``width`` tags) can be
converted to it; intersections are where the centre lines meet.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from streetnavd.errors import InputError


@dataclass(frozen=True)
class MapJunction:
    name: str
    north_m: float
    east_m: float
    street_widths_m: tuple[float, ...]  # of the streets that meet here (known widths)


def read_street_map(path: Path) -> list[MapJunction]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON street map: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("streets"), list) \
            or not isinstance(data.get("intersections"), list):
        raise InputError(f"{path}: a street map needs lists 'streets' and 'intersections'")
    widths: dict[str, float] = {}
    for i, s in enumerate(data["streets"]):
        try:
            name, width = str(s["name"]), float(s["width_m"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: streets[{i}]: needs name and width_m") from None
        if not (math.isfinite(width) and width > 0):
            raise InputError(f"{path}: streets[{i}].width_m: must be a positive number")
        widths[name] = width
    out = []
    for i, j in enumerate(data["intersections"]):
        try:
            n, e = float(j["north_m"]), float(j["east_m"])
            names = [str(x) for x in j["streets"]]
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: intersections[{i}]: needs north_m, east_m and streets") from None
        missing = [x for x in names if x not in widths]
        if missing:
            raise InputError(f"{path}: intersections[{i}].streets: unknown street(s) {', '.join(missing)}")
        out.append(MapJunction(str(j.get("name", f"j{i}")), n, e, tuple(widths[x] for x in names)))
    return out
