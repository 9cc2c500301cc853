"""The time a run has left, from the rate of the phase that each remaining env step runs in."""

from __future__ import annotations

import datetime


class RemainingTime:
    """Warm-up steps (physics and acting only) are far faster than update-phase steps, so each
    remaining step is charged at its own phase's rate: the warm-up rate measured so far, and the
    update-phase rate measured so far or, before any update phase has been seen, the warm-up rate
    plus what a learner timing adds per env step (`timed_extra_step_seconds`)."""

    def __init__(self, warmup_steps: int, total_steps: int):
        self.warmup_steps, self.total_steps = warmup_steps, total_steps
        self._seconds = {"warmup": 0.0, "update": 0.0}
        self._steps = {"warmup": 0, "update": 0}
        self.timed_extra_step_seconds: float | None = None

    def record(self, end_step: int, steps: int, seconds: float) -> None:
        """An episode (or any stretch) of `steps` env steps that ended at `end_step`."""
        phase = "warmup" if end_step <= self.warmup_steps else "update"
        self._steps[phase] += steps
        self._seconds[phase] += seconds

    def _rate(self, phase: str) -> float | None:
        """Seconds per env step of a phase measured so far."""
        return self._seconds[phase] / self._steps[phase] if self._steps[phase] else None

    def estimate(self, env_steps: int) -> tuple[float | None, str]:
        """(seconds left or None, how the update phase was estimated)."""
        warmup_left = max(0, self.warmup_steps - env_steps)
        update_left = self.total_steps - env_steps - warmup_left
        warmup, update, source = self._rate("warmup"), self._rate("update"), "measured"
        if update is None and warmup is not None and self.timed_extra_step_seconds is not None:
            update, source = warmup + self.timed_extra_step_seconds, "timed at start"
        if (warmup_left and warmup is None) or (update_left and update is None):
            return None, "not yet timed"
        return warmup_left * (warmup or 0.0) + update_left * (update or 0.0), source

    def describe(self, env_steps: int) -> str:
        """'ETA 2:26:12 (update phase measured)', or why there is none yet."""
        seconds, source = self.estimate(env_steps)
        if seconds is None:
            return "ETA after the first update-phase timing"
        return f"ETA {datetime.timedelta(seconds=int(seconds))} (update phase {source})"
