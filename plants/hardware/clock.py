"""The host's estimate of a device's clock: host time minus device time, as the records arrive."""

from __future__ import annotations

import collections
import math


class ClockOffset:
    """min(host time - device time) over the last ``window_s`` of host time: the clock offset plus the smallest
    transport latency, following a drift between the two clocks (a moving minimum, in constant memory per
    window: each new value drops the older ones it undercuts).

    Parameters
    ----------
    window_s : host time the minimum is taken over, s
    """

    def __init__(self, window_s: float = 10.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"clock offset: expected a positive window in s, got {window_s!r}")
        self.window_s = float(window_s)
        self._q: collections.deque[tuple[float, float]] = collections.deque()

    def update(self, host_s: float, device_s: float) -> None:
        """One record of device stamp ``device_s`` received at host time ``host_s``."""
        value = host_s - device_s
        q = self._q
        while q and q[-1][1] >= value:
            q.pop()
        q.append((host_s, value))
        while q[0][0] < host_s - self.window_s:
            q.popleft()

    def reset(self) -> None:
        """The device's clock began again: forget the old offset."""
        self._q.clear()

    @property
    def value_s(self) -> float | None:
        """The estimate, s (None before the first record)."""
        return self._q[0][1] if self._q else None
