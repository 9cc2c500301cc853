"""Opens a run's checkpoints for the tools that read them: a policy checkpoint as an agent that
acts, as the run did or changed (evaluator, Q visualizer, critic agreement, exploration rollouts),
a full checkpoint with its replay's complete episodes (critic bias, exploration report)."""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np

# Evaluation episode i runs on task seed EVAL_SEED_BASE + i: disjoint from training seeds, and the
# same episodes for every checkpoint and every run, so scores are paired across them.
EVAL_SEED_BASE = 1_000_000


def load_policy(path: str, agent_overrides: dict[str, Any] | None = None, seed: int = 0
                ) -> tuple[Any, dict[str, Any]]:
    """The agent saved in a policy checkpoint folder, ready for act(obs, "eval"), and its metadata;
    `agent_overrides` (config.agent fields, as config.with_agent_overrides takes them) change how
    it acts."""
    from gac_dmc.agents import make_agent, unknown_agent
    from gac_dmc.checkpointing import IncompatibleCheckpoint, restore_path
    from gac_dmc.config import saved_config, with_agent_overrides

    tree, meta = restore_path(path)
    try:  # fields added since the checkpoint was written hold what it used: their defaults
        config = saved_config(meta["config"])
        if problem := unknown_agent([config.agent.name]):
            raise ValueError(problem)
    except (KeyError, TypeError, ValueError) as e:
        raise IncompatibleCheckpoint(f"{path} does not fit this gac_dmc's agents: {e}") from None
    if agent_overrides:
        config = with_agent_overrides(config, agent_overrides)
    try:
        agent = make_agent(config.agent, meta["obs_dim"], meta["act_dim"], device="cpu",
                           seed=seed)
        agent.load_policy_state(tree)
    except (KeyError, TypeError, ValueError) as e:
        if agent_overrides:  # another agent's networks: a bad request, not a bad checkpoint
            raise ValueError(f"{config.agent.name} cannot act with this run's "
                             f"{meta['config']['agent']['name']} networks: {e}") from None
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
    from gac_dmc.checkpointing import requested_steps, restore_path
    from gac_dmc.config import saved_config
    from gac_dmc.replay import ReplayBuffer
    from gac_dmc.workdir import RunPaths

    if not os.path.isdir(workdir):
        raise ValueError(f"no run folder at {workdir}")
    checkpoints = RunPaths(os.path.abspath(workdir)).checkpoints
    step = requested_steps(checkpoints, step, "full")[-1]
    tree, meta = restore_path(os.path.join(checkpoints, str(step)))
    config = saved_config(meta["config"])
    replay = ReplayBuffer(config.replay_capacity, meta["obs_dim"], meta["act_dim"], seed=0)
    replay.load_state(tree["replay"])
    episodes = replay.recent_episodes(len(replay))
    if "last" not in tree["replay"] and not tree["loop"].get("needs_reset", True):
        episodes = episodes[:-1]  # saved before episode ends were stored: the newest is unfinished
    if not episodes:
        raise ValueError(f"the replay at step {step} holds no complete episode yet")
    return FullCheckpoint(step, tree, meta, config, replay, episodes)
