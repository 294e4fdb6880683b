"""Is this camera frame fit to navigate on? A pure, per-frame check (no clock, no I/O).

A frame is refused when it has the wrong size or format, is black (lens covered, sensor dead)
or saturated (sun straight in, exposure runaway), or repeats the previous frame. A repeat is a
frame whose mean absolute difference (MAD) from the previous one is below ``frozen_mad_dn``
grey levels, or whose bytes are identical. A real static scene is *not* a repeat: two exposures
of the same ground differ by the sensor noise (a read noise of 2 DN alone gives a MAD of about
2.3 DN between two frames), so the threshold sits well under it. A driver that hands out the
same buffer again, or a pipeline that re-encodes a stuck frame (differences of a grey level or
so on a few pixels), falls under it.

The first repeat is already refused (an estimate from it would say "not moving" while the
vehicle flies on); ``frozen_frames`` repeats in a row make the camera *frozen*, which the
daemon treats as a camera failure. Frames that stop coming at all are the caller's to time:
:class:`FrameHealth` only sees frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OK = "ok"
WRONG_SIZE = "wrong_size"
BAD_FORMAT = "bad_format"
BLACK = "black"
SATURATED = "saturated"
REPEAT = "repeat"  # like the previous frame, not yet ``frozen_frames`` in a row
FROZEN = "frozen"
#: Verdicts that count as a camera failure (a repeat alone does not, yet).
FAILURES = (WRONG_SIZE, BAD_FORMAT, BLACK, SATURATED, FROZEN)


@dataclass(frozen=True)
class FrameHealthConfig:
    #: This many repeats of one frame in a row make the camera frozen.
    frozen_frames: int = 5
    #: Mean absolute difference (grey levels) under which a frame repeats the previous one.
    frozen_mad_dn: float = 0.5
    #: Black: at least ``flat_fraction`` of the pixels at or below this grey level.
    black_level_dn: int = 16
    #: Saturated: at least ``flat_fraction`` of the pixels at or above this grey level.
    saturated_level_dn: int = 250
    flat_fraction: float = 0.97
    #: Every n-th row and column is looked at (a 300x300 frame: 5600 pixels at 4).
    sample_step_px: int = 4

    def __post_init__(self) -> None:
        if self.frozen_frames < 1:
            raise ValueError("FrameHealthConfig.frozen_frames must be >= 1")
        if not 0.0 < self.flat_fraction <= 1.0:
            raise ValueError("FrameHealthConfig.flat_fraction must be in (0, 1]")
        if self.sample_step_px < 1:
            raise ValueError("FrameHealthConfig.sample_step_px must be >= 1")


@dataclass(frozen=True)
class FrameVerdict:
    status: str
    #: Mean absolute difference from the previous frame (grey levels), when there was one.
    mad_dn: float | None = None
    #: Repeats of the same frame in a row, this one included.
    repeats: int = 0

    @property
    def usable(self) -> bool:
        """True when the navigator may use the frame."""
        return self.status == OK

    @property
    def failure(self) -> bool:
        return self.status in FAILURES


class FrameHealth:
    """Checks each frame against the expected size and the previous frame; see the module docstring."""

    def __init__(self, width_px: int | None = None, height_px: int | None = None,
                 config: FrameHealthConfig | None = None):
        self.width_px = width_px
        self.height_px = height_px
        self.config = config or FrameHealthConfig()
        self._previous: np.ndarray | None = None
        self._repeats = 0
        self.counts: dict[str, int] = {}

    def reset(self) -> None:
        self._previous = None
        self._repeats = 0

    def check(self, image: np.ndarray) -> FrameVerdict:
        verdict = self._check(image)
        self.counts[verdict.status] = self.counts.get(verdict.status, 0) + 1
        return verdict

    def _check(self, image: np.ndarray) -> FrameVerdict:
        c = self.config
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2 or image.size == 0:
            self.reset()
            return FrameVerdict(BAD_FORMAT)
        h, w = image.shape
        if (self.width_px is not None and w != self.width_px) or (self.height_px is not None and h != self.height_px):
            self.reset()
            return FrameVerdict(WRONG_SIZE)
        sample = image[:: c.sample_step_px, :: c.sample_step_px]
        n = sample.size
        flat = c.flat_fraction * n
        if np.count_nonzero(sample <= c.black_level_dn) >= flat:
            self.reset()
            return FrameVerdict(BLACK)
        if np.count_nonzero(sample >= c.saturated_level_dn) >= flat:
            self.reset()
            return FrameVerdict(SATURATED)
        previous = self._previous
        self._previous = image
        if previous is None or previous.shape != image.shape:
            self._repeats = 0
            return FrameVerdict(OK)
        if np.array_equal(previous, image):
            mad = 0.0
        else:
            prev_sample = previous[:: c.sample_step_px, :: c.sample_step_px]
            mad = float(np.mean(np.abs(sample.astype(np.int16) - prev_sample.astype(np.int16))))
        if mad < c.frozen_mad_dn:
            # Compare the next frame with the first of the run, so a slow creep still counts.
            self._previous = previous
            self._repeats += 1
            status = FROZEN if self._repeats >= c.frozen_frames else REPEAT
            return FrameVerdict(status, mad, self._repeats)
        self._repeats = 0
        return FrameVerdict(OK, mad)


__all__ = ["FAILURES", "FrameHealth", "FrameHealthConfig", "FrameVerdict"]
