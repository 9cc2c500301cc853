"""Opens a run's checkpoints for the tools that read them: a policy checkpoint as an agent that
acts (evaluator, Q visualizer, critic agreement), a full checkpoint with its replay's complete
episodes (critic bias, exploration report)."""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np

# Evaluation episode i runs on task seed EVAL_SEED_BASE + i: disjoint from training seeds, and the
# same episodes for every checkpoint and every run, so scores are paired across them.
EVAL_SEED_BASE = 1_000_000


def load_policy(path: str):
    """The agent saved in a policy checkpoint folder, ready for act(obs, "eval"), and its metadata."""
    from ml_collections import ConfigDict

    from gac_dmc.agents import AGENTS, make_agent
    from gac_dmc.checkpointing import IncompatibleCheckpoint, restore_path
    from gac_dmc.config import complete_saved

    tree, meta = restore_path(path)
    try:  # fields added since the checkpoint was written hold what it used: their defaults
        agent_config = ConfigDict(complete_saved(meta["config"])["agent"])
        if agent_config.name not in AGENTS:
            raise ValueError(f"unknown agent {agent_config.name!r}")
        agent = make_agent(agent_config, meta["obs_dim"], meta["act_dim"], device="cpu", seed=0)
        agent.load_policy_state(tree)
    except (KeyError, TypeError, ValueError) as e:
        raise IncompatibleCheckpoint(f"{path} does not fit this gac_dmc's agents: {e}") from None
    return agent, meta


class FullCheckpoint(NamedTuple):
    """A full checkpoint opened for reading what training saw."""

    step: int
    tree: dict[str, Any]
    meta: dict[str, Any]
    config: Any  # the run's ConfigDict, completed with the defaults of fields added since
    replay: Any  # a ReplayBuffer holding the saved transitions
    episodes: list[np.ndarray]  # the replay's complete episodes, oldest first: slot indices

    def acted_at(self, slots: np.ndarray) -> np.ndarray:
        """The env step at which each slot's action was taken (the newest's took the run to
        `step`)."""
        return self.step - self.config.action_repeat * (self.replay.written_after(slots) + 1)


def load_full(workdir: str, step: int | None) -> FullCheckpoint:
    """A run's newest full checkpoint (or `step`'s) with what training saw: its replay and the
    complete episodes in it."""
    from ml_collections import ConfigDict

    from gac_dmc.checkpointing import requested_steps, restore_path
    from gac_dmc.config import complete_saved
    from gac_dmc.replay import ReplayBuffer
    from gac_dmc.workdir import RunPaths

    if not os.path.isdir(workdir):
        raise ValueError(f"no run folder at {workdir}")
    checkpoints = RunPaths(os.path.abspath(workdir)).checkpoints
    step = requested_steps(checkpoints, step, "full")[-1]
    tree, meta = restore_path(os.path.join(checkpoints, str(step)))
    config = ConfigDict(complete_saved(meta["config"]))
    replay = ReplayBuffer(config.replay_capacity, meta["obs_dim"], meta["act_dim"], seed=0)
    replay.load_state(tree["replay"])
    episodes = replay.recent_episodes(len(replay))
    if "last" not in tree["replay"] and not tree["loop"].get("needs_reset", True):
        episodes = episodes[:-1]  # saved before episode ends were stored: the newest is unfinished
    if not episodes:
        raise ValueError(f"the replay at step {step} holds no complete episode yet")
    return FullCheckpoint(step, tree, meta, config, replay, episodes)
