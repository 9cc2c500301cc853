"""The remaining-time estimate charges each remaining step at its own phase's rate."""

import pytest

from gac_dmc.progress import RemainingTime


def test_eta_charges_warmup_and_update_steps_at_their_own_rates():
    eta = RemainingTime(warmup_steps=10_000, total_steps=110_000)
    assert eta.describe(0) == "ETA after the first update-phase timing"
    eta.record(end_step=1000, steps=1000, seconds=4.0)  # warm-up: 250 env steps/s
    assert eta.estimate(1000) == (None, "not yet timed")
    eta.timed_extra_step_seconds = 0.012  # a learner timing: 12 ms more per update-phase step
    seconds, source = eta.estimate(1000)
    assert source == "timed at start"
    assert seconds == pytest.approx(9000 * 0.004 + 100_000 * 0.016)
    eta.record(end_step=11_000, steps=1000, seconds=20.0)  # measured: 50 env steps/s
    seconds, source = eta.estimate(11_000)
    assert source == "measured" and seconds == pytest.approx(99_000 * 0.02)
    assert eta.describe(11_000) == "ETA 0:33:00 (update phase measured)"
    assert eta.estimate(110_000)[0] == 0.0
