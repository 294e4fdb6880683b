"""Malformed files (issue 8 item 6): configs, missions and camera images never crash, they are refused.

Seeded mutations of the shipped configs (config/*.yaml) and of a scenario mission (with its
templates): lines deleted, duplicated, swapped or re-indented, characters inserted, scalars
replaced by other types (strings, lists, maps, NaN, huge numbers, nulls), keys renamed, and the
same on the parsed structure. Every one either loads or raises InputError with a message that
names the file: nothing else ever escapes. Truncated and corrupt images in a FolderSource are
skipped with a reason; the good ones still come through.
"""

from __future__ import annotations

import random
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from streetnavd.config import load_config
from streetnavd.errors import InputError
from streetnavd.mission import load_mission
from streetnavd.onboard.camera.sources import FolderSource

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "config").glob("*.yaml"))

_ODD_VALUES = ["", "x", "-1", "0", "1e309", ".nan", "-.inf", "null", "true", "[]", "{}", "[1, 2]", "{a: 1}",
               "'udpout:127.0.0.1:99999'", "999999999999999999999", "2.5", "\"\\x00\"", "~", "!!binary AAAA",
               "&a 1", "*a", "'", "\"", "- 3", "0x1F", "1_000", "2026-12-12"]


def mutate_text(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        if not lines:
            lines = ["{"]
        i = rng.randrange(len(lines))
        op = rng.randrange(8)
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[i])
        elif op == 2:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 3:
            lines[i] = " " * rng.randint(0, 5) + lines[i].lstrip()
        elif op == 4:
            k = rng.randint(0, len(lines[i]))
            lines[i] = lines[i][:k] + rng.choice(":-[]{}#&*!|>'\"%@`,?\t\x00é") + lines[i][k:]
        elif op == 5 and ":" in lines[i]:
            key, _, _ = lines[i].partition(":")
            lines[i] = f"{key}: {rng.choice(_ODD_VALUES)}"
        elif op == 6 and ":" in lines[i]:
            key, sep, rest = lines[i].partition(":")
            lines[i] = key.rstrip() + rng.choice(["x", "_", "S", ""]) + sep + rest
        else:
            lines = lines[: rng.randint(0, len(lines))]  # truncated file
    return "\n".join(lines) + "\n"


def mutate_data(data, rng: random.Random):
    """Replace, delete or add one item somewhere in a parsed YAML structure."""
    odd = rng.choice([None, -1, 0, 1e309, float("nan"), "", "??", [], {}, [1, "a"], {"z": None}, True, 10**30,
                      -1e-300, "../../../etc/passwd"])
    if isinstance(data, dict) and data:
        key = rng.choice(list(data))
        op = rng.randrange(4)
        if op == 0:
            data[key] = odd
        elif op == 1:
            del data[key]
        elif op == 2:
            data[f"{key}_unknown"] = odd
        else:
            data[key] = mutate_data(data[key], rng)
    elif isinstance(data, list) and data:
        i = rng.randrange(len(data))
        op = rng.randrange(3)
        if op == 0:
            data[i] = odd
        elif op == 1:
            del data[i]
        else:
            data[i] = mutate_data(data[i], rng)
    else:
        return odd
    return data


def _fuzz_file(load, original: Path, out: Path, n: int, seed: int) -> Counter:
    rng = random.Random(seed)
    text = original.read_text()
    outcomes: Counter = Counter()
    for k in range(n):
        if k % 2:
            mutated = mutate_text(text, rng)
        else:
            data = yaml.safe_load(text)
            for _ in range(rng.randint(1, 3)):
                data = mutate_data(data, rng)
            mutated = yaml.safe_dump(data, allow_unicode=True) if rng.random() < 0.9 else repr(data)
        out.write_text(mutated, encoding="utf-8")
        message = None
        try:
            load(out)
        except InputError as exc:
            message = str(exc)
        # Anything else propagates and fails the test, with the mutated file left in tmp_path.
        if message is None:
            outcomes["loaded"] += 1
        else:
            assert str(out) in message, message  # the message names the file
            outcomes["refused"] += 1
    return outcomes


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.name)
@pytest.mark.slow
def test_mutated_configs_load_or_are_refused_with_input_error(tmp_path, config):
    outcomes = _fuzz_file(load_config, config, tmp_path / "mutated.yaml", n=250, seed=sum(config.name.encode()))
    assert outcomes["refused"] > 60 and outcomes["loaded"] > 10, outcomes


@pytest.mark.slow
def test_mutated_missions_load_or_are_refused_with_input_error(tmp_path, paper):
    src = paper.mission.source
    assert src is not None and src.exists()
    work = tmp_path / "m"
    shutil.copytree(src.parent, work)
    original = work / "mission.yaml"
    before = original.read_bytes()
    outcomes = _fuzz_file(load_mission, original, work / "mutated.yaml", n=400, seed=5)
    assert outcomes["refused"] > 150 and outcomes["loaded"] > 10, outcomes
    assert original.read_bytes() == before  # the mission we started from is untouched
    assert load_mission(original).name == paper.mission.name


def test_truncated_and_corrupt_images_are_skipped_with_a_reason(tmp_path):
    rng = np.random.default_rng(0)
    good = rng.integers(30, 220, (60, 80), dtype=np.uint8)
    folder = tmp_path / "frames"
    folder.mkdir()
    ok_png, ok_jpg = cv2.imencode(".png", good)[1].tobytes(), cv2.imencode(".jpg", good)[1].tobytes()
    files = {
        "00_good.png": ok_png,
        "01_truncated.png": ok_png[: len(ok_png) // 2],
        "02_good.jpg": ok_jpg,
        "03_truncated.jpg": ok_jpg[: len(ok_jpg) * 2 // 3],
        "04_empty.png": b"",
        "05_garbage.jpg": bytes(rng.integers(0, 256, 500, dtype=np.uint8)),
        "06_text.png": b"not an image at all\n",
        "07_header_only.png": ok_png[:40],
        "08_good.png": ok_png,
    }
    for name, data in files.items():
        (folder / name).write_bytes(data)
    src = FolderSource(folder)
    frames = [src.latest() for _ in files]
    delivered = [f for f in frames if f is not None]
    assert [f.index for f in delivered] == [0, 2, 8]
    assert all(f.image.shape == good.shape for f in delivered)
    assert np.array_equal(delivered[0].image, good)
    skipped = dict(src.skipped)
    assert set(skipped) == {n for n in files if "good" not in n}
    assert skipped["03_truncated.jpg"].startswith("truncated JPEG")
    assert all(reason for reason in skipped.values())
    assert src.errors == 6 and not src.alive
