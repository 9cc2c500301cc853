"""TD3 (Fujimoto et al., 2018): deterministic actor, clipped double Q, target policy smoothing and
delayed policy and target updates."""

from __future__ import annotations

import copy
from typing import Any, Sequence

import numpy as np
import torch

from gac_dmc import torch_state
from gac_dmc.agents.base import ACT_MODES, ActorCritic, critic_regression
from gac_dmc.networks import Critic, DeterministicActor


class TD3(ActorCritic):
    """TD3; RRS overrides `td_target` and `actor_q`, which critic the actor follows."""

    # Fujimoto et al. act uniformly at random before learning: a deterministic actor at its
    # initialisation outputs about 0, and its exploration noise alone covers little of [-1, 1].
    PAPER_WARMUP_ACTIONS = "uniform"

    def __init__(self, obs_dim: int, act_dim: int, *, hidden_dims: Sequence[int] = (256, 256),
                 num_critics: int = 2, actor_lr: float = 3e-4, critic_lr: float = 3e-4,
                 gamma: float = 0.99, tau: float = 5e-3, policy_noise: float = 0.2,
                 noise_clip: float = 0.5, policy_delay: int = 2, exploration_noise: float = 0.1,
                 critic_blocks: int = 0, critic_width: int = 512, actor_blocks: int = 0,
                 actor_width: int = 256, init: str = "default", device: str = "cpu", seed: int = 0,
                 **options):
        super().__init__(
            lambda: DeterministicActor(obs_dim, act_dim, hidden_dims, actor_blocks, actor_width,
                                       init),
            lambda: Critic(obs_dim, act_dim, hidden_dims, num_critics, critic_blocks, critic_width,
                           init),
            obs_dim=obs_dim, actor_lr=actor_lr, critic_lr=critic_lr, gamma=gamma, tau=tau,
            device=device, seed=seed, **options)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.policy_noise, self.noise_clip = policy_noise, noise_clip
        self.policy_delay, self.exploration_noise = policy_delay, exploration_noise
        self.num_updates = 0

    def noise(self, shape: torch.Size, std: float) -> torch.Tensor:
        return std * torch.randn(shape, generator=self.generator, device=self.device)

    # ---- acting ----------------------------------------------------------------------------
    @torch.inference_mode()
    def act(self, obs: np.ndarray, mode: str, step: int = 0) -> tuple[np.ndarray, dict[str, float]]:
        """The actor's action, plus Gaussian exploration noise outside evaluation (in warm-up too,
        unless warmup_actions="uniform")."""
        if mode not in ACT_MODES:
            raise ValueError(f"unknown act mode {mode!r}; expected one of {ACT_MODES}")
        action = self.actor(self.observe(obs, mode))
        if mode == "warmup" and self.warmup_actions == "uniform":
            action = self.uniform_action(action)
        elif mode != "eval":
            action = (action + self.noise(action.shape, self.exploration_noise)).clamp(-1.0, 1.0)
        return action[0].cpu().numpy(), {}

    # ---- learning --------------------------------------------------------------------------
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """A critic step; every policy_delay-th update also an actor step and the target updates."""
        b = self.tensors(batch)
        self.num_updates += 1
        with self.autocast():
            critic_loss, info = self.critic_loss(b)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        if self.num_updates % self.policy_delay == 0:
            with self.autocast():
                actor_loss, actor_info = self.actor_loss(b["obs"])
            self.actor_opt.zero_grad()
            actor_loss.backward(inputs=list(self.actor.parameters()))
            self.actor_opt.step()
            self.soft_update(self.critic_target, self.critic)
            self.soft_update(self.actor_target, self.actor)
            info.update(actor_info)
        return {k: float(v) for k, v in info.items()}

    def critic_loss(self, b: dict[str, torch.Tensor]
                    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Every critic regresses to td_target at the smoothed target action."""
        with torch.no_grad():
            next_action = self.actor_target(b["next_obs"])
            noise = self.noise(next_action.shape, self.policy_noise)
            next_action = (next_action + noise.clamp(-self.noise_clip, self.noise_clip)).clamp(-1, 1)
            next_q = self.critic_target(b["next_obs"], next_action)
            target = self.td_target(b["reward"], b["discount"], next_q)
        return critic_regression(self.critic(b["obs"], b["action"]), target)

    def td_target(self, reward: torch.Tensor, discount: torch.Tensor,
                  next_q: torch.Tensor) -> torch.Tensor:
        """r + gamma * discount * min over the target critics' [num_critics, B] values."""
        return reward + self.gamma * discount * next_q.min(0).values

    def actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Maximise the first critic at the actor's action, as in TD3."""
        loss = -self.actor_q(self.critic(obs, self.actor(obs))).mean()
        return loss, {"actor_loss": loss.detach()}

    def actor_q(self, q: torch.Tensor) -> torch.Tensor:
        return q[0]

    # ---- state -----------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The whole learner state: shared parts, target actor and the update count of the delay."""
        return {**super().state(), "actor_target": torch_state.module_to_numpy(self.actor_target),
                "num_updates": self.num_updates}

    def reset_networks(self) -> None:
        super().reset_networks()
        self.actor_target.load_state_dict(self.actor.state_dict())

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        torch_state.module_from_numpy(self.actor_target, state["actor_target"])
        self.num_updates = int(state["num_updates"])
