"""Asking the autopilot for one parameter until it answers: at most every ``retry_s``, at most
``max_requests`` times. The pacing the daemon's parameter checks share (the yaw source, the
estimate's delay, the re-anchoring): each decides what the answer means; this only says when to ask."""

from __future__ import annotations

from dataclasses import dataclass

ASK = "ask"  # send PARAM_REQUEST_READ now (counted)
WAIT = "wait"  # asked less than retry_s ago
EXHAUSTED = "exhausted"  # retry_s after the last of max_requests: no answer is coming


@dataclass(kw_only=True)
class ParamRequests:
    retry_s: float = 1.0
    max_requests: int = 5
    requests: int = 0
    _last_request_s: float | None = None

    def _pace(self, now_s: float) -> str:
        """ASK, WAIT or EXHAUSTED at ``now_s``; ASK counts the request."""
        if self._last_request_s is not None and now_s - self._last_request_s < self.retry_s:
            return WAIT
        if self.requests >= self.max_requests:
            return EXHAUSTED
        self._last_request_s = now_s
        self.requests += 1
        return ASK
