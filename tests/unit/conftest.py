"""Fixtures shared by unit-test files: the 2 Hz fly-over recording (test_cli, test_replay_exit)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from streetnavd.sim.city import WorldConfig
from streetnavd.sim.map_gap import MapCapture
from tests.conftest import cached_world, run_once


@dataclass(frozen=True)
class Flyover:
    """``streetnavd sim --flyover --record REC --frame-rate-hz 2 --report REPORT``, run as a user runs it."""

    record: Path
    report: Path
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture(scope="session")
def flyover_2hz(tmp_path_factory: pytest.TempPathFactory) -> Flyover:
    """The seed-0 paper mission flown over on a scripted trajectory at 2 Hz, recorded: once per test
    run for every worker (the recording is only read; a test that changes it works on a copy)."""

    def fly(out: Path) -> dict:
        # The world and its map survey (--map-gap season, the default) once, for every worker.
        cached_world(WorldConfig(seed=0))
        cached_world(WorldConfig(seed=0), MapCapture.for_gap("season", 0))
        r = subprocess.run([sys.executable, "-m", "streetnavd", "sim", "--flyover", "--record", str(out / "rec"),
                            "--frame-rate-hz", "2", "--report", str(out / "report.json")],
                           capture_output=True, text=True, timeout=240.0, cwd=out, check=False)
        return {"returncode": r.returncode, "stdout": r.stdout, "stderr": r.stderr}

    out, got = run_once(tmp_path_factory, "flyover-2hz", fly)
    return Flyover(out / "rec", out / "report.json", got["returncode"], got["stdout"], got["stderr"])
