"""A frame source that breaks on schedule, wrapping a real one: for camera-failure tests.

Faults are windows of the frame clock (``Frame.t_s``, so the simulation's clock in ``streetnavd
sim``), written like the fake autopilot's ``T:ACTION`` as ``START-END:KIND`` or ``START:KIND``
(to the end):

===========  ==================================================================================
``freeze``   the last good frame again and again (identical bytes; new time and index)
``jitter``   the last good frame with +-1 grey level of noise on a few pixels (a re-encoded
             stuck frame: *nearly* identical)
``black``    dark frames (lens cap: grey levels 0..3)
``saturate`` white frames (255)
``resize``   the frame at half its size (a camera that came back in another mode)
``stop``     no frames at all
``fog``      the scene washed out (fog, a misted or defocused lens): the frame blurred until no
             texture is left, with fresh sensor noise, so it is neither dark, bright nor frozen:
             the camera looks healthy and it is the navigator's VO that must notice
===========  ==================================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from streetnavd.errors import InputError
from streetnavd.onboard.camera.sources import Frame

KINDS = ("freeze", "jitter", "black", "saturate", "resize", "stop", "fog")


@dataclass(frozen=True)
class CameraFault:
    kind: str
    start_s: float
    end_s: float = math.inf

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def parse_camera_fault(spec: str) -> CameraFault:
    """``"12-15:freeze"`` -> ``CameraFault("freeze", 12.0, 15.0)``; InputError names the problem."""
    when, sep, kind = spec.partition(":")
    kind = kind.strip().lower()
    if not sep or kind not in KINDS:
        raise InputError(f"camera fault {spec!r}: expected START[-END]:KIND with KIND one of {', '.join(KINDS)}")
    start, _, end = when.partition("-")
    try:
        start_s = float(start)
        end_s = float(end) if end else math.inf
    except ValueError:
        raise InputError(f"camera fault {spec!r}: times must be seconds") from None
    if start_s < 0 or end_s <= start_s:
        raise InputError(f"camera fault {spec!r}: need 0 <= START < END")
    return CameraFault(kind, start_s, end_s)


class FaultyCameraSource:
    """Wraps ``source`` (anything with ``latest()``) and applies the active :class:`CameraFault`."""

    def __init__(self, source, faults: tuple[CameraFault, ...] | list[CameraFault] = (), seed: int = 0):
        self.source = source
        self.faults = tuple(faults)
        self._rng = np.random.default_rng(seed)
        self._last_good: Frame | None = None
        self.applied: dict[str, int] = {}

    def active_fault(self, t_s: float) -> CameraFault | None:
        return next((f for f in self.faults if f.active(t_s)), None)

    def latest(self) -> Frame | None:
        frame = self.source.latest()
        if frame is None:
            return None
        fault = self.active_fault(frame.t_s)
        if fault is None:
            self._last_good = frame
            return frame
        self.applied[fault.kind] = self.applied.get(fault.kind, 0) + 1
        image = frame.image
        if fault.kind == "stop":
            return None
        if fault.kind in ("freeze", "jitter"):
            if self._last_good is None:
                self._last_good = frame
            image = self._last_good.image
            if fault.kind == "freeze":
                image = image.copy()  # a new buffer with the same bytes, as a driver re-delivers it
            else:
                noise = self._rng.integers(-1, 2, size=image.shape) * (self._rng.random(image.shape) < 0.1)
                image = np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
        elif fault.kind == "black":
            image = self._rng.integers(0, 4, size=image.shape, dtype=np.uint8)
        elif fault.kind == "saturate":
            image = np.full_like(image, 255)
        elif fault.kind == "fog":
            washed = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 40.0)
            washed += self._rng.normal(0.0, 2.0, image.shape).astype(np.float32)
            image = np.clip(washed, 0, 255).astype(np.uint8)
        elif fault.kind == "resize":
            image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
        return replace(frame, image=image)

    @property
    def alive(self) -> bool:
        return getattr(self.source, "alive", True)

    def close(self) -> None:
        self.source.close()


__all__ = ["KINDS", "CameraFault", "FaultyCameraSource", "parse_camera_fault"]
