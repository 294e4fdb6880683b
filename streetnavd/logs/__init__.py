"""What a flight leaves behind and what replays it: recordings, tlogs, flight logs, log directories.

May import :mod:`streetnavd.core`, :mod:`streetnavd.mavlink` and the shared top-level modules.
Never the daemon (:mod:`streetnavd.onboard`), the simulator or the commands.
"""
