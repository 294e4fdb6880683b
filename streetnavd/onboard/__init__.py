"""What runs on the drone: the daemon, its MAVLink vehicle link, the camera, the control socket.

May import :mod:`streetnavd.core`, :mod:`streetnavd.mavlink`, :mod:`streetnavd.logs` and the
shared top-level modules (config, mission, errors, log). Never :mod:`streetnavd.sim`,
:mod:`streetnavd.analysis`, :mod:`streetnavd.planning` or :mod:`streetnavd.commands`
(tests/unit/test_import_rules.py).
"""
