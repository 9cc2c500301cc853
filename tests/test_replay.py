import numpy as np

from gac_dmc.replay import ReplayBuffer


def fill(buffer, n, start=0):
    for i in range(start, start + n):
        buffer.add(np.full(3, i), np.full(2, -i), float(i), 1.0, np.full(3, i + 1), False)


def test_ring_keeps_the_newest_transitions():
    buffer = ReplayBuffer(capacity=5, obs_dim=3, act_dim=2, seed=0)
    fill(buffer, 8)
    assert len(buffer) == 5
    batch = buffer.sample(200)
    assert set(batch["reward"].tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    np.testing.assert_array_equal(batch["next_obs"][:, 0], batch["obs"][:, 0] + 1)
    assert batch["obs"].dtype == np.float32 and batch["action"].shape == (200, 2)


def test_state_round_trip_samples_identically():
    a = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=1)
    fill(a, 13)
    a.sample(4)
    b = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=99)
    b.load_state(a.state())
    fill(a, 2, 100), fill(b, 2, 100)
    for _ in range(3):
        x, y = a.sample(7), b.sample(7)
        assert all(np.array_equal(x[k], y[k]) for k in x)


def test_a_million_humanoid_transitions_fit_in_0_7_gb():
    buffer = ReplayBuffer(capacity=1_000_000, obs_dim=67, act_dim=21, seed=0)
    assert buffer.nbytes <= 0.7e9
