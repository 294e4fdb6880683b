"""Argument types shared by several commands."""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path


def size_wxh(text: str) -> tuple[int, int]:
    """``300x300`` -> (300, 300); used by ``--camera`` and ``--size``."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 300x300, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"image size must be 16..8192 px a side, got {text!r}")
    return w, h


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def bounded_float(lo: float, hi: float):
    """An argparse type: a number within ``lo..hi``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not lo <= v <= hi:  # (NaN fails this too)
            raise argparse.ArgumentTypeError(f"must be within {lo:g}..{hi:g}, got {text!r}")
        return v

    return parse


def param_assignment(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` (an autopilot parameter): ``EK3_SRC1_YAW=6`` -> ("EK3_SRC1_YAW", 6.0)."""
    m = re.fullmatch(r"\s*([A-Z][A-Z0-9_]{0,15})\s*=\s*(\S+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with an ArduPilot parameter name, got {text!r}")
    try:
        v = float(m.group(2))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{m.group(1)}: not a number: {m.group(2)!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{m.group(1)}: must be finite, got {m.group(2)!r}")
    return m.group(1), v


def seed(text: str) -> int:
    """A random seed: an integer 0..2**32-1 (numpy's generators refuse negative ones)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"a seed is 0..4294967295, got {text!r}")
    return v


def output_file(text: str) -> Path:
    """A file to write: not an existing directory; its folder is created when the file is written."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name (e.g. {p / 'out'}...)")
    _creatable(p.parent, text)
    return p


def output_dir(text: str) -> Path:
    """A directory to write into: not an existing file."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    _creatable(p, text)
    return p


def _creatable(folder: Path, text: str) -> None:
    """The nearest existing ancestor of ``folder`` must be a writable directory."""
    q = folder
    while not q.exists() and q != q.parent:
        q = q.parent
    if not q.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text}: {q} is not a directory")
    if not os.access(q, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text}: {q} is not writable")
