"""``streetnavd run`` with a serial autopilot that is not plugged in yet: it waits, ready and
feeding the watchdog, instead of exiting into systemd's restart limit."""

from __future__ import annotations

from streetnavd.commands.run import wait_for_serial_device


class Notes:
    def __init__(self):
        self.calls = []

    def ready(self, status=None):
        self.calls.append(("ready", status))

    def watchdog(self):
        self.calls.append(("watchdog", None))


class Log:
    def __init__(self):
        self.events = []

    def warning(self, event, **kw):
        self.events.append(event)

    info = warning


def test_waits_for_the_device_while_ready_and_fed():
    polls = {"n": 0}

    def exists(path):
        assert path == "/dev/ttyACM0"
        polls["n"] += 1
        return polls["n"] > 5  # plugged in at the sixth look

    slept = []
    notes, log = Notes(), Log()
    wait_for_serial_device("serial:/dev/ttyACM0:115200", notes, log, exists=exists, sleep=slept.append)
    assert notes.calls[0] == ("ready", "running, waiting for the serial device /dev/ttyACM0")
    assert notes.calls.count(("watchdog", None)) == 4 and slept == [0.5] * 4 + [1.0]
    assert log.events == ["serial_device_missing", "serial_device_present"]


def test_no_wait_for_a_present_device_or_a_network_link():
    notes, log = Notes(), Log()
    wait_for_serial_device("serial:/dev/null:115200", notes, log, sleep=lambda s: None)
    wait_for_serial_device("udpin:0.0.0.0:14550", notes, log, exists=lambda p: False, sleep=lambda s: None)
    assert notes.calls == [] and log.events == []
