"""What every agent holds: an actor, a critic ensemble with its target critics, Adam and one RNG,
and what every agent may switch on: observation normalisation, n-step returns, network resets,
decoupled weight decay."""

from __future__ import annotations

import copy
import functools
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from gac_dmc import torch_state
from gac_dmc.adam import Adam
from gac_dmc.networks import Critic
from gac_dmc.running_norm import RunningNorm

ACT_MODES = ("warmup", "explore", "eval")


def critic_regression(q: torch.Tensor, target: torch.Tensor
                      ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Each critic's MSE to its target ([B], or [num_critics, B]: one per critic), summed."""
    loss = (q - target).pow(2).mean(-1).sum()
    return loss, {"critic_loss": loss.detach(), "q_mean": q.detach().mean(),
                  "target_q_mean": target.mean()}


def n_step_fold(reward: torch.Tensor, discount: torch.Tensor, next_obs: torch.Tensor,
                continues: torch.Tensor, gamma: float
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Folds n consecutive transitions ([B, n] rewards, discounts and continuation flags,
    [B, n, D] next observations) into one: R = sum_k gamma^k (prod_{j<k} d_j) r_k over the steps
    still in the episode, bootstrapping from the last of them. The returned discount is
    gamma^L prod_{j<=L} d_j (L: that last step), so the usual target R + gamma * discount * V
    discounts V by gamma^(L+1)."""
    n = reward.shape[1]
    live = continues.to(reward.dtype)
    # Steps past the end hold another episode's or never-written (arbitrary, maybe NaN) values.
    reward, discount = torch.where(continues, reward, 0.0), torch.where(continues, discount, 1.0)
    next_obs = torch.where(continues[..., None], next_obs, 0.0)
    prefix = torch.cumprod(torch.cat([torch.ones_like(discount[:, :1]), discount[:, :-1]], 1), 1)
    powers = gamma ** torch.arange(n, dtype=reward.dtype, device=reward.device)
    weights = powers * prefix * live
    last = live.sum(1).long() - 1
    rows = torch.arange(reward.shape[0], device=reward.device)
    folded_discount = (weights * discount)[rows, last]
    return (weights * reward).sum(1), folded_discount, next_obs[rows, last]


class ActorCritic:
    """The parts SAC and TD3 share; subclasses add their losses, update and acting."""

    # Warm-up actions as the agent's own paper acts before learning (config agent.warmup_actions
    # None): the policy, as the authors' rlkit code does for every agent it runs.
    PAPER_WARMUP_ACTIONS = "policy"

    def __init__(self, make_actor: Callable[[], nn.Module], make_critic: Callable[[], Critic], *,
                 obs_dim: int, actor_lr: float, critic_lr: float, gamma: float, tau: float,
                 device: str, seed: int, bf16: bool = False, normalize_obs: bool = False,
                 warmup_actions: str | None = None, weight_decay: float = 0.0,
                 target_init: str = "copy"):
        self.device = torch.device(device)
        self.bf16 = bf16
        self.warmup_actions = warmup_actions or self.PAPER_WARMUP_ACTIONS
        self.gamma, self.tau = gamma, tau
        self._make_actor, self._make_critic = make_actor, make_critic
        self.target_init = target_init
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor = make_actor().to(self.device)
            self.critic = make_critic().to(self.device)
            target = self.fresh_target(self.critic)
        self.critic_target = target.to(self.device).requires_grad_(False)
        self.actor_lr, self.critic_lr, self.weight_decay = actor_lr, critic_lr, weight_decay
        self.generator = torch.Generator(self.device)
        self.generator.manual_seed(seed + 1)
        self.obs_norm = RunningNorm(obs_dim) if normalize_obs else None
        self.statistics_frozen = False  # True: training-mode acting leaves obs_norm as it is

    def fresh_target(self, critic: Critic) -> Critic:
        """Target critics as a copy of `critic`, or (target_init="independent", as the authors'
        rlkit builds them) drawn anew from torch's RNG, left for the soft updates to pull in."""
        return self._make_critic() if self.target_init == "independent" else copy.deepcopy(critic)

    def observe(self, obs: np.ndarray, mode: str) -> torch.Tensor:
        """The observation as the networks take it; training observations update the statistics
        unless they are frozen (tools that act from a checkpoint without training)."""
        if self.obs_norm is not None and mode != "eval" and not self.statistics_frozen:
            self.obs_norm.update(obs)
        return self.normalize(torch.as_tensor(obs, device=self.device).unsqueeze(0))

    @torch.inference_mode()
    def nonfinite_output(self, obs: np.ndarray) -> str | None:
        """Which network's output at `obs` is NaN or inf ("actor", then "critic" at the policy's
        action; None: neither), with no side effect: such networks diverge whatever the rates."""
        obs_t = self.observe(obs, "eval")
        out = self.actor(obs_t)
        if not all(torch.isfinite(o).all() for o in (out if isinstance(out, tuple) else (out,))):
            return "actor"
        action = torch.as_tensor(self.act(obs, "eval")[0], device=self.device).unsqueeze(0)
        return None if torch.isfinite(self.critic(obs_t, action)).all() else "critic"

    def uniform_action(self, like: torch.Tensor) -> torch.Tensor:
        """Uniform in [-1, 1]^A, from the agent's RNG: warm-up with warmup_actions="uniform"."""
        return torch.rand(like.shape, generator=self.generator, device=self.device) * 2.0 - 1.0

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def tensors(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """A replay batch on the device: n-step windows folded, observations normalised."""
        b = {k: torch.as_tensor(v, device=self.device) for k, v in batch.items()}
        if "continues" in b:
            b["reward"], b["discount"], b["next_obs"] = n_step_fold(
                b["reward"], b["discount"], b["next_obs"], b.pop("continues"), self.gamma)
        b["obs"], b["next_obs"] = self.normalize(b["obs"]), self.normalize(b["next_obs"])
        return b

    def reset_networks(self) -> None:
        """Periodic reset (Nikishin et al., 2022): fresh actor, critics and target critics drawn
        from the agent's RNG, and fresh optimizer moments; the replay and temperature stay."""
        seed = int(torch.randint(2 ** 31 - 1, (), generator=self.generator, device=self.device))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor.load_state_dict(self._make_actor().state_dict())
            self.critic.load_state_dict(self._make_critic().state_dict())
            self.critic_target.load_state_dict(self.fresh_target(self.critic).state_dict())
        for opt in (self.actor_opt, self.critic_opt):
            opt.state.clear()

    # Adam, or AdamW (decoupled decay, as SimBa trains) where weight_decay > 0; built on first
    # use, as an agent that only acts (the evaluator) has no moments to hold.
    @functools.cached_property
    def actor_opt(self) -> Adam:
        return Adam(self.actor.parameters(), self.actor_lr, self.weight_decay)

    @functools.cached_property
    def critic_opt(self) -> Adam:
        return Adam(self.critic.parameters(), self.critic_lr, self.weight_decay)

    def autocast(self) -> torch.autocast:
        """The context of a loss's forward pass: bf16 matmuls when config.agent.bf16 is on."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)

    @torch.no_grad()
    def soft_update(self, target: nn.Module, online: nn.Module) -> None:
        """Polyak averaging of target towards online at rate tau."""
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), self.tau)

    def on_episode_end(self, env_steps: int) -> None:
        """Called by the trainer when a training episode ends; most agents need nothing here."""

    def task_q(self, q: torch.Tensor) -> torch.Tensor:
        """The critics' values [num_critics, B] as estimates of the task's own discounted return
        (for inspection); most agents' critics learn exactly that."""
        return q

    def critic_groups(self) -> list[str]:
        """A label per critic naming what it learns (for inspection); most agents' are alike."""
        return ["all"] * self.critic.num_critics

    # ---- state -----------------------------------------------------------------------------
    def policy_state(self) -> dict[str, Any]:
        """What acting and Q inspection need: actor and online critics."""
        state = {"actor": torch_state.module_to_numpy(self.actor),
                 "critic": torch_state.module_to_numpy(self.critic)}
        if self.obs_norm is not None:
            state["obs_norm"] = self.obs_norm.state()
        return state

    def load_policy_state(self, state: dict[str, Any]) -> None:
        torch_state.module_from_numpy(self.actor, state["actor"])
        torch_state.module_from_numpy(self.critic, state["critic"])
        if self.obs_norm is not None:
            self.obs_norm.load_state(state["obs_norm"])

    def state(self) -> dict[str, Any]:
        """The shared learner state as numpy arrays: networks, optimizers, RNG."""
        return {
            **self.policy_state(),
            "critic_target": torch_state.module_to_numpy(self.critic_target),
            "actor_opt": torch_state.optimizer_to_numpy(self.actor_opt),
            "critic_opt": torch_state.optimizer_to_numpy(self.critic_opt),
            "generator": torch_state.generator_to_numpy(self.generator),
        }

    def load_exploration_state(self, state: dict[str, Any]) -> None:
        """What acting in training needs of a full state beyond the policy (none here), so that
        tools that read a run explore as it did."""

    def load_state(self, state: dict[str, Any]) -> None:
        self.load_policy_state(state)
        self.load_exploration_state(state)
        torch_state.module_from_numpy(self.critic_target, state["critic_target"])
        torch_state.optimizer_from_numpy(self.actor_opt, state["actor_opt"])
        torch_state.optimizer_from_numpy(self.critic_opt, state["critic_opt"])
        torch_state.generator_from_numpy(self.generator, state["generator"])
