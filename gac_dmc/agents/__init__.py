"""Agents by name, and the explicit route from a config's `agent` section to an agent.

Each agent reads exactly the fields listed for it in FIELDS, passed to its constructor; the
trainer reads TRAINER_FIELDS for every agent. A field that the chosen agent does not read is
refused by gac_dmc.config.validate when it is set away from its default, and a string field
outside CHOICES always. This module loads no torch: configs validate, and sweeps and their dry
runs start, without it; an agent's class loads on first use (`agent_class`, or
`from gac_dmc.agents import GAC`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the class loads torch
    from gac_dmc.agents.base import ActorCritic

AGENTS = ("gac", "sac", "td3", "oac", "rrs")  # each is module gac_dmc.agents.<name>, class NAME

SHAPE_FIELDS = ("hidden_dims", "num_critics", "critic_blocks", "critic_width", "actor_blocks",
                "actor_width")  # what the networks' parameter shapes follow
_NETWORKS = SHAPE_FIELDS + ("init", "target_init")
_TRAINING = ("actor_lr", "critic_lr", "gamma", "tau", "weight_decay", "bf16", "normalize_obs",
             "warmup_actions")
_SOFT = ("alpha_lr", "init_alpha", "target_entropy", "target_pessimism", "log_std_min",
         "log_std_max", "log_std_squash", "update_order", "temperature_loss")  # SAC's trainer
_DETERMINISTIC = ("policy_noise", "noise_clip", "policy_delay", "exploration_noise")  # TD3's
FIELDS = {
    "sac": _NETWORKS + _TRAINING + _SOFT,
    "gac": _NETWORKS + _TRAINING + _SOFT + ("num_samples", "sample_range", "beta",
                                            "epoch_env_steps", "q_choice", "greedy",
                                            "pi_e_from"),
    "oac": _NETWORKS + _TRAINING + _SOFT + ("beta_ub", "delta"),
    "td3": _NETWORKS + _TRAINING + _DETERMINISTIC,
    "rrs": _NETWORKS + _TRAINING + _DETERMINISTIC + ("reward_shifts", "redraw_env_steps"),
}
TRAINER_FIELDS = ("name", "n_step")  # n_step: the replay's n-step windows, for every agent
CHOICES = {  # the values of the agents' string fields
    "q_choice": ("max", "random", "min", "mean"),  # which critic scores pi_E's candidates
    # When pi_E starts: with the update phase (the paper's), or once the critics have been
    # trained on a non-zero reward (until then GAC explores as SAC does, and beta_t's epochs
    # count from then).
    "pi_e_from": ("warmup", "reward"),
    "warmup_actions": ("policy", "uniform"),  # None in a config: the agent's paper's
    "init": ("default", "orthogonal", "rlkit"),
    "target_init": ("copy", "independent"),
    "log_std_squash": ("clip", "tanh"),
    "update_order": ("rlkit", "actor_first"),
    "temperature_loss": ("log_alpha", "alpha"),
}


def agent_class(name: str) -> type:
    """The class of agent `name` (one of AGENTS), imported now: this is where torch loads."""
    return getattr(importlib.import_module(f"gac_dmc.agents.{name}"), name.upper())


def __getattr__(attr: str) -> type:
    """`from gac_dmc.agents import GAC` loads the class as agent_class does."""
    if attr.lower() in AGENTS and attr.isupper():
        return agent_class(attr.lower())
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def unknown_agent(names: Any) -> str | None:
    """The one line that names the first of `names` that is no agent, with those that are."""
    strangers = [name for name in names if name not in AGENTS]
    if not strangers:
        return None
    return f"unknown agent {strangers[0]!r}; valid agents: {', '.join(sorted(AGENTS))}"


def readers(field: str) -> list[str]:
    """The agents whose constructors read config.agent.<field>."""
    return [name for name, fields in FIELDS.items() if field in fields]


def make_agent(agent_config: Any, obs_dim: int, act_dim: int, *, device: str,
               seed: int) -> ActorCritic:
    """Builds `agent_config.name` from exactly the fields FIELDS lists for it; bf16 None (auto)
    becomes whether `device` runs bf16 natively."""
    from gac_dmc.device import native_bf16

    kwargs = {k: tuple(agent_config[k]) if isinstance(agent_config[k], list) else agent_config[k]
              for k in FIELDS[agent_config.name]}
    if kwargs["bf16"] is None:
        kwargs["bf16"] = native_bf16(device)
    return agent_class(agent_config.name)(obs_dim, act_dim, **kwargs, device=device, seed=seed)
