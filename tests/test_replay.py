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


def fill_episodes(replay: ReplayBuffer, episodes: int, length: int, first: int = 0) -> None:
    """Episodes first, first + 1, ... whose transitions hold the episode in their reward and
    their step in the episode in their action."""
    for e in range(first, first + episodes):
        for t in range(length):
            replay.add(np.zeros(2), np.array([t]), float(e), 1.0, np.zeros(2), t == length - 1)


def rewards_of(replay: ReplayBuffer, episodes: list) -> list:
    return [replay._data["reward"][s].tolist() for s in episodes]


def test_recent_episodes_are_complete_and_in_time_order():
    replay = ReplayBuffer(capacity=8, obs_dim=2, act_dim=1, seed=0)
    fill_episodes(replay, episodes=2, length=3)  # not wrapped: both episodes complete
    assert rewards_of(replay, replay.recent_episodes(5)) == [[0, 0, 0], [1, 1, 1]]
    fill_episodes(replay, episodes=2, length=3, first=2)  # wrapped: 4 oldest slots overwritten
    episodes = replay.recent_episodes(5)  # so episode 1, with 2 of 3 left, is not one
    assert rewards_of(replay, episodes) == [[2, 2, 2], [3, 3, 3]]
    assert all(replay._data["action"][s, 0].tolist() == [0, 1, 2] for s in episodes)
    assert rewards_of(replay, replay.recent_episodes(1)) == [[3, 3, 3]]
    assert replay.recent_episodes(0) == []


def test_a_full_ring_keeps_the_episodes_that_straddle_its_end():
    replay = ReplayBuffer(capacity=6, obs_dim=2, act_dim=1, seed=0)
    fill_episodes(replay, episodes=2, length=3)  # exactly full, the ring not yet wrapped
    assert rewards_of(replay, replay.recent_episodes(5)) == [[1, 1, 1]]  # the oldest unprovable
    fill_episodes(replay, episodes=1, length=4, first=2)  # slots 0-3: episode 2 straddles nothing
    fill_episodes(replay, episodes=1, length=3, first=3)  # slots 4, 5, 0: across the ring's end
    episodes = replay.recent_episodes(5)
    assert rewards_of(replay, episodes) == [[3, 3, 3]]
    assert episodes[0].tolist() == [4, 5, 0]


def test_first_reward_is_the_oldest_held_rewarded_transition():
    replay = ReplayBuffer(capacity=4, obs_dim=2, act_dim=1, seed=0)
    assert replay.first_reward() is None
    for reward, last in [(0.0, False), (0.0, True), (0.0, False), (0.5, False), (2.0, True)]:
        replay.add(np.zeros(2), np.zeros(1), reward, 1.0, np.zeros(2), last)
    assert replay.first_reward() == (2, 1, 0.5)  # the ring dropped the first transition
