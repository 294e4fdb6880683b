"""The simulated camera's renderer in a second process, rendering each frame ahead of its arrival.

A frame is rendered once its last row has been exposed and reaches the daemon its latency later
(30-120 ms, streetnavd.onboard.camera.sources.SimCameraSource); in between, the closed loop steps
the autopilot and the daemon works on the frames before it. :class:`RenderAhead` renders in a
forked worker process during that time, so that on two cores the renderer costs the loop almost
nothing. The worker renders the frames in the order they are asked for with its own copy of the
renderer (forked: the world is shared, not copied), so its state (the sensor noise generator)
advances exactly as rendering in line would advance it: the same frames, to the bit.

A thread would not do: the renderer's many small NumPy and OpenCV steps hold the interpreter
lock between them (tried: the loop 6 % faster, the daemon's own frame time 50 % longer).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from typing import Any

import numpy as np

#: Seconds to wait for the worker to finish when closing before it is terminated.
CLOSE_TIMEOUT_S = 5.0
#: ``STREETNAVD_RENDER_AHEAD=0``: render in line. For as many flights at once as there are cores
#: (tools/evaluate.py --jobs, the test suite's workers): no core is free then, and the second
#: process only adds its cost (seed 0: 52.6 s of CPU against 46.8 s in line, the same flight).
RENDER_AHEAD_ENV = "STREETNAVD_RENDER_AHEAD"


def _serve(renderer, conn) -> None:
    """The worker: render each request in order, answer (True, image) or (False, exception)."""
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        pose, kw = request
        try:
            conn.send((True, renderer.render(pose, **kw)))
        except Exception as exc:  # every failure goes back to the caller, raised there
            conn.send((False, exc))


class _Pending:
    """One frame being rendered: :meth:`result` waits for it (and raises what the render raised)."""

    def __init__(self, owner: RenderAhead, index: int):
        self._owner = owner
        self._index = index

    def result(self) -> np.ndarray:
        return self._owner._result(self._index)


class RenderAhead:
    """A renderer's ``render`` (in line) and ``submit`` (ahead, in the worker process).

    ``camera`` and ``effects`` are the wrapped renderer's. Only the worker renders once this
    exists: do not call the wrapped renderer's ``render`` yourself. Use :func:`render_ahead`,
    which falls back to the renderer itself where processes cannot be forked."""

    def __init__(self, renderer):
        ctx = multiprocessing.get_context("fork")
        self.camera = renderer.camera
        self.effects = getattr(renderer, "effects", None)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(renderer, child), name="sim-render", daemon=True)
        self._proc.start()
        child.close()
        self._sent = 0
        self._received = 0
        self._results: dict[int, tuple[bool, Any]] = {}

    def submit(self, pose, **kw) -> _Pending:
        """Start rendering ``pose`` (keywords as Renderer.render); the frame is the result's."""
        self._drain()  # the worker never waits on a full pipe while this process sends
        self._conn.send((pose, kw))
        self._sent += 1
        return _Pending(self, self._sent - 1)

    def render(self, pose, **kw) -> np.ndarray:
        return self.submit(pose, **kw).result()

    def _drain(self) -> None:
        while self._conn.poll():
            self._receive()

    def _receive(self) -> None:
        try:
            self._results[self._received] = self._conn.recv()
        except EOFError:
            raise RuntimeError("the render worker process died") from None
        self._received += 1

    def _result(self, index: int) -> np.ndarray:
        while index not in self._results:
            if index < self._received:
                raise RuntimeError(f"frame {index}'s render was already taken or dropped")
            self._receive()
        # Frames asked for before this one and never collected (overtaken by a newer frame, as
        # SimCameraSource drops them) are not wanted any more.
        for k in [k for k in self._results if k < index]:
            del self._results[k]
        ok, value = self._results.pop(index)
        if not ok:
            raise value
        return value

    def close(self) -> None:
        if self._proc is None:
            return
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(None)
        self._proc.join(CLOSE_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._conn.close()
        self._proc = None


def render_ahead(renderer):
    """``renderer`` wrapped in a :class:`RenderAhead`, or itself where ``fork`` is not available
    or ``$STREETNAVD_RENDER_AHEAD`` is ``0``."""
    if "fork" not in multiprocessing.get_all_start_methods() or os.environ.get(RENDER_AHEAD_ENV) == "0":
        return renderer
    return RenderAhead(renderer)
