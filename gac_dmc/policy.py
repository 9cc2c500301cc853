"""Loads a policy checkpoint as an agent that acts; shared by the evaluator and the Q visualizer."""

from __future__ import annotations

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
