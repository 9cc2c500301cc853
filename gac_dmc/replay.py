"""A preallocated numpy ring buffer of transitions, with its sampling RNG in its state."""

from __future__ import annotations

from typing import Any

import numpy as np


class ReplayBuffer:
    """Uniform replay over the last `capacity` transitions; float32 throughout."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int):
        self.capacity = capacity
        shapes = {"obs": (obs_dim,), "action": (act_dim,), "reward": (), "discount": (),
                  "next_obs": (obs_dim,)}
        # np.empty reserves address space only; pages are touched as transitions arrive.
        self._data = {k: np.empty((capacity, *s), dtype=np.float32) for k, s in shapes.items()}
        self._last = np.empty(capacity, dtype=bool)  # the transition ends its episode
        self._index = 0
        self._size = 0
        self._rng = np.random.Generator(np.random.PCG64(seed))

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        """Memory of the full buffer once filled."""
        return sum(a.nbytes for a in self._data.values()) + self._last.nbytes

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, discount: float,
            next_obs: np.ndarray, last: bool) -> None:
        """One transition; `last` marks the final one of its episode (terminal or time limit),
        where n-step windows stop."""
        i = self._index
        self._last[i] = last
        self._data["obs"][i] = obs
        self._data["action"][i] = action
        self._data["reward"][i] = reward
        self._data["discount"][i] = discount
        self._data["next_obs"][i] = next_obs
        self._index = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)

    def sample(self, batch_size: int, n_step: int = 1,
               rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """A batch drawn uniformly with replacement (by `rng` instead of the buffer's own, which
        is part of the training state, for batches that must not change training). With
        n_step > 1, reward, discount and next_obs hold the n transitions from each drawn one on
        ([B, n], [B, n, D]), and `continues` [B, n] says which of them are still in its episode
        and already written."""
        idx = (rng or self._rng).integers(0, self._size, size=batch_size)
        batch = {k: a[idx] for k, a in self._data.items()}
        if n_step == 1:
            return batch
        window = (idx[:, None] + np.arange(n_step)) % self.capacity
        written_after = self.written_after(idx)
        follows = ~self._last[window[:, :-1]]
        continues = np.concatenate([np.ones((batch_size, 1), bool), follows], 1)
        continues = np.logical_and.accumulate(continues, 1)
        continues &= np.arange(n_step) <= written_after[:, None]
        batch.update(reward=self._data["reward"][window], discount=self._data["discount"][window],
                     next_obs=self._data["next_obs"][window], continues=continues)
        return batch

    def written_after(self, slots: np.ndarray) -> np.ndarray:
        """How many transitions were added after each slot's (0: the newest)."""
        return (self._index - 1 - slots) % self.capacity

    def _oldest_first(self) -> np.ndarray:
        """Slot indices of the held transitions in the order they were added."""
        return np.arange(self._index - self._size, self._index) % self.capacity

    def recent_episodes(self, count: int) -> list[np.ndarray]:
        """Slot indices of the last `count` complete episodes, oldest first, each in time order:
        inspection of what training saw, without touching the sampling RNG."""
        order = self._oldest_first()
        ends = np.flatnonzero(self._last[order])
        # before the first end, an episode is complete only if the ring has not overwritten its start
        starts = np.concatenate([[0 if self._size < self.capacity else -1], ends[:-1] + 1])
        episodes = [order[s:e + 1] for s, e in zip(starts, ends) if s >= 0]
        return episodes[-count:] if count > 0 else []

    def first_reward(self) -> tuple[int, int, float] | None:
        """Of the oldest held transition with a non-zero reward: how many held transitions and
        episode ends come before it, and its reward; None where no held transition has one."""
        order = self._oldest_first()
        rewards = self._data["reward"][order]
        rewarded = np.flatnonzero(rewards)
        if not rewarded.size:
            return None
        i = int(rewarded[0])
        return i, int(self._last[order[:i]].sum()), float(rewards[i])

    def state(self) -> dict[str, Any]:
        """The filled part, the insert position and the sampling RNG."""
        return {"data": {k: a[:self._size] for k, a in self._data.items()},
                "last": self._last[:self._size], "index": self._index, "size": self._size,
                "rng": _json_safe(self._rng.bit_generator.state)}

    def load_state(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"saved replay holds {size} transitions, capacity is {self.capacity}")
        for k, a in self._data.items():
            saved = np.asarray(state["data"][k])
            if saved.shape[1:] != a.shape[1:]:
                raise ValueError(f"replay field {k} has shape {saved.shape[1:]}, "
                                 f"expected {a.shape[1:]}")
            a[:size] = saved
        if "last" in state:
            self._last[:size] = np.asarray(state["last"], dtype=bool)
        else:  # saved before episode ends were stored: a transition that the next one does not
            # start from ends its episode (the next slot is the oldest once the ring has wrapped)
            nxt = (np.arange(size) + 1) % max(size, 1)
            self._last[:size] = (self._data["obs"][nxt] != self._data["next_obs"][:size]).any(-1)
        self._size, self._index = size, int(state["index"])
        self._rng.bit_generator.state = _from_json_safe(state["rng"])


def _json_safe(bit_state: dict) -> dict:
    """PCG64's 128-bit integers as decimal strings, so any JSON reader keeps them exact."""
    return {"bit_generator": bit_state["bit_generator"],
            "state": {k: str(v) for k, v in bit_state["state"].items()},
            "has_uint32": int(bit_state["has_uint32"]), "uinteger": int(bit_state["uinteger"])}


def _from_json_safe(tree: dict) -> dict:
    return {"bit_generator": tree["bit_generator"],
            "state": {k: int(v) for k, v in tree["state"].items()},
            "has_uint32": int(tree["has_uint32"]), "uinteger": int(tree["uinteger"])}
