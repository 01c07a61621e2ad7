"""Real-time pacing of the simulation thread: every step, never a dropped one.

Each step has a wall-clock deadline ``dt / speed`` after the previous one. A step that
comes early waits for it; a late one runs at once and the deadline moves to now (no
burst of catch-up steps), so when the machine cannot keep up the simulation slows down
rather than skipping physics; :attr:`Pacer.realtime_factor` says by how much.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

#: Seconds of wall time over which the real-time factor and the rates are measured.
RATE_WINDOW_S = 1.0
#: Below this share of the asked speed the simulation counts as behind.
BEHIND_SHARE = 0.95


class RateMeter:
    """Events per second over the last ``window_s`` of wall time (state: event times)."""

    def __init__(
        self, window_s: float = RATE_WINDOW_S, clock: Callable[[], float] = time.perf_counter
    ):
        self.window_s, self.clock = window_s, clock
        self._times: deque[float] = deque()

    def tick(self) -> None:
        """Count one event now."""
        now = self.clock()
        self._times.append(now)
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def rate_hz(self) -> float:
        """Events per second in the window (0 before two events)."""
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class Pacer:
    """Deadlines for steps of ``dt_s`` simulated seconds (module docstring).

    Args:
        dt_s: simulated time per step (s).
        clock, sleep: the wall clock and the wait (swappable for tests).
    """

    def __init__(
        self,
        dt_s: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.dt_s, self.clock, self.sleep = dt_s, clock, sleep
        self._deadline: float | None = None
        self._steps = RateMeter(clock=clock)
        self.late_steps = 0

    def restart(self) -> None:
        """Forget the deadline (after a pause: the next step runs at once)."""
        self._deadline = None

    def wait(self, speed: float) -> None:
        """Wait for the next step's deadline at ``speed`` times real time (> 0)."""
        now = self.clock()
        if self._deadline is None:
            self._deadline = now
        self._deadline += self.dt_s / speed
        if self._deadline > now:
            self.sleep(self._deadline - now)
        else:  # late: run now, never skip the step, and do not race to catch up
            self.late_steps += 1
            self._deadline = now
        self._steps.tick()

    def realtime_factor(self) -> float:
        """Simulated seconds per wall second over the last second."""
        return self._steps.rate_hz() * self.dt_s

    def behind(self, speed: float) -> bool:
        """Whether the simulation runs measurably slower than asked."""
        factor = self.realtime_factor()
        return 0.0 < factor < BEHIND_SHARE * speed
