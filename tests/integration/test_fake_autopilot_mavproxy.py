"""MAVProxy (from PyPI) driving ``streetnavd fake-autopilot`` non-interactively over loopback UDP.

MAVProxy reads its commands from stdin when stdin is not a terminal, so a pipe is all it takes: no
pseudo-terminal and no ``--non-interactive`` (which would ignore stdin). ``--no-state`` keeps it
from writing logs; closing stdin makes it exit.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from streetnavd.sim.autopilot_params import PARAM_SPECS

from .conftest import EstimateFeeder, fake_process, wait_until

pytestmark = pytest.mark.slow

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
if MAVPROXY is None:
    pytest.skip("MAVProxy is not installed (pip install --no-deps MAVProxy)", allow_module_level=True)


class MavProxy:
    """A MAVProxy process whose stdin we write and whose output lines we read."""

    def __init__(self, master: str, cwd: Path):
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master={master}", "--no-state", "--streamrate=4", "--source-system=255"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            cwd=cwd, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.transcript.append(line)
            if text in line:
                return line
        raise TimeoutError(f"MAVProxy did not print {text!r} in {timeout_s} s; got:\n" + "\n".join(self.transcript))

    def close(self) -> int:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()  # EOF on stdin ends MAVProxy's input loop
        try:
            rc = self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(5)
        self._reader.join(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return rc


def test_mavproxy_guided_arm_takeoff_and_parameters(tmp_path):
    with fake_process(tmp_path, n_links=2, extra_args=("--param", "WPNAV_SPEED_UP=500")) as fp, \
            EstimateFeeder(fp.ports[1]) as feeder:
        wait_until(feeder.origin_confirmed.is_set, 15, "origin acknowledged")
        mp = MavProxy(f"udpout:127.0.0.1:{fp.ports[0]}", tmp_path)
        try:
            mp.expect("Detected vehicle 1:1", 20)
            n_params = int(mp.expect("Received", 20).split("Received")[1].split()[0])
            assert n_params == len(PARAM_SPECS)  # the whole table (63 since issue 16's PSC/ATC/EK3 tuning)
            mp.send("mode GUIDED")
            mp.expect("DO_SET_MODE: ACCEPTED", 5)
            mp.expect("Mode GUIDED", 5)
            mp.send("arm throttle")
            mp.expect("COMPONENT_ARM_DISARM: ACCEPTED", 5)
            mp.expect("ARMED", 5)
            mp.send("takeoff 10")
            mp.expect("NAV_TAKEOFF: ACCEPTED", 5)
            wait_until(lambda: feeder.last_truth_ned is not None and -feeder.last_truth_ned[2] > 9.7, 15,
                       "the vehicle (truth) climbed to 10 m")
            mp.send("param show GUID_TIMEOUT")
            assert mp.expect("GUID_TIMEOUT", 5).split()[-1] == "3.0"
            mp.send("param set GUID_TIMEOUT 4.5")
            # "param show" prints MAVProxy's cache, which the autopilot's PARAM_VALUE echo updates.
            for _ in range(20):
                mp.send("param show GUID_TIMEOUT")
                value = mp.expect("GUID_TIMEOUT", 5).split()[-1]
                if value == "4.5":
                    break
                time.sleep(0.25)
            assert value == "4.5"
            mp.send("status GLOBAL_POSITION_INT")
            line = mp.expect("relative_alt", 5)
            rel_alt_mm = int(line.split("relative_alt :")[1].split(",")[0])
            assert abs(rel_alt_mm - 10000) < 600
        finally:
            rc = mp.close()
        assert rc in (0, 1)  # MAVProxy exits 1 after a stop by EOF
        transcript = "\n".join(mp.transcript)
        assert "Traceback" not in transcript
        assert "fence breach" not in transcript
