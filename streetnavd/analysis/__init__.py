"""Analysis after the flight: error statistics against truth and the paper's figures.

Pure computation over records. May import :mod:`streetnavd.core` and the shared top-level
modules; never the daemon, the simulator, the links or the commands.
"""
