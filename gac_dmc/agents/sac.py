"""Soft Actor-Critic with automatic temperature: the trainer shared by SAC, GAC and OAC.

By default one update follows the authors' (OAC/rlkit) order: the temperature is stepped first and
its new value used; then critic and actor losses are computed from the same parameters and both
stepped. update_order="actor_first" is the SimBa repository's order: actor, then temperature, then
the critic with the new actor and temperature.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import numpy as np
import torch

from gac_dmc import torch_state
from gac_dmc.adam import Adam
from gac_dmc.agents.base import ACT_MODES, ActorCritic, critic_regression
from gac_dmc.networks import Actor, Critic, tanh_gaussian_sample


class SAC(ActorCritic):
    """SAC; GAC and OAC subclass it and change `explore`, how the agent acts while training."""

    def __init__(self, obs_dim: int, act_dim: int, *, hidden_dims: Sequence[int] = (256, 256),
                 num_critics: int = 2, actor_lr: float = 3e-4, critic_lr: float = 3e-4,
                 alpha_lr: float = 3e-4, gamma: float = 0.99, tau: float = 5e-3,
                 init_alpha: float = 1.0, target_entropy: float | None = None,
                 target_pessimism: float = 1.0, critic_blocks: int = 0, critic_width: int = 512,
                 actor_blocks: int = 0, actor_width: int = 256, init: str = "default",
                 log_std_min: float = -20.0, log_std_max: float = 2.0,
                 log_std_squash: str = "clip", update_order: str = "rlkit",
                 temperature_loss: str = "log_alpha", device: str = "cpu", seed: int = 0,
                 **options):
        super().__init__(
            lambda: Actor(obs_dim, act_dim, hidden_dims, actor_blocks, actor_width, init,
                          log_std_min, log_std_max, log_std_squash),
            lambda: Critic(obs_dim, act_dim, hidden_dims, num_critics, critic_blocks, critic_width,
                           init),
            obs_dim=obs_dim, actor_lr=actor_lr, critic_lr=critic_lr, gamma=gamma, tau=tau,
            device=device, seed=seed, **options)
        self.target_pessimism = target_pessimism
        self.update_order, self.temperature_loss = update_order, temperature_loss
        self.target_entropy = float(-act_dim if target_entropy is None else target_entropy)
        self.log_alpha = torch.tensor(float(np.log(init_alpha)), device=self.device,
                                      requires_grad=True)
        self.alpha_lr = alpha_lr

    @functools.cached_property
    def alpha_opt(self) -> Adam:
        return Adam([self.log_alpha], self.alpha_lr)

    # ---- acting ----------------------------------------------------------------------------
    @torch.inference_mode()
    def act(self, obs: np.ndarray, mode: str, step: int = 0) -> tuple[np.ndarray, dict[str, float]]:
        """An action in [-1, 1]^A; `step` counts env steps since warm-up ended (for schedules)."""
        if mode not in ACT_MODES:
            raise ValueError(f"unknown act mode {mode!r}; expected one of {ACT_MODES}")
        obs_t = self.observe(obs, mode)
        mu, log_std = self.actor(obs_t)
        if mode == "eval":
            action, info = torch.tanh(mu), {}
        elif mode == "warmup" and self.warmup_actions == "uniform":
            action, info = self.uniform_action(mu), {}
        elif mode == "warmup":
            action, info = tanh_gaussian_sample(mu, log_std, self.generator)[0], {}
        else:
            action, info = self.explore(obs_t, mu, log_std, step)
        return action[0].cpu().numpy(), info

    def explore(self, obs: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor,
                step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """SAC explores with a sample of its own policy."""
        return tanh_gaussian_sample(mu, log_std, self.generator)[0], {}

    # ---- learning --------------------------------------------------------------------------
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One gradient step of temperature, critics and actor on a replay batch."""
        b = self.tensors(batch)
        with self.autocast():
            mu, log_std = self.actor(b["obs"])
            action_pi, log_pi = tanh_gaussian_sample(mu, log_std, self.generator)
        actor_first = self.update_order == "actor_first"
        if actor_first:
            with self.autocast():
                actor_loss, actor_info = self.actor_loss(b["obs"], action_pi, log_pi,
                                                         self.log_alpha.detach().exp())
            self.actor_opt.zero_grad()
            actor_loss.backward(inputs=list(self.actor.parameters()))
            self.actor_opt.step()
        alpha_loss = self.alpha_loss(log_pi)
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        alpha = self.log_alpha.detach().exp()

        with self.autocast():
            critic_loss, critic_info = self.critic_loss(b, alpha)
            if not actor_first:
                actor_loss, actor_info = self.actor_loss(b["obs"], action_pi, log_pi, alpha)
        self.critic_opt.zero_grad()
        critic_loss.backward(inputs=list(self.critic.parameters()))
        if not actor_first:  # both gradients from the same parameters, then both steps
            self.actor_opt.zero_grad()
            actor_loss.backward(inputs=list(self.actor.parameters()))
        self.critic_opt.step()
        if not actor_first:
            self.actor_opt.step()
        self.soft_update(self.critic_target, self.critic)
        info = {"alpha_loss": alpha_loss.detach(), "alpha": alpha, **critic_info, **actor_info}
        return {k: float(v) for k, v in info.items()}

    def alpha_loss(self, log_pi: torch.Tensor) -> torch.Tensor:
        """Temperature loss driving the policy entropy towards target_entropy; its gradient is
        scaled by alpha itself with temperature_loss="alpha" (the SimBa repository's)."""
        scale = self.log_alpha if self.temperature_loss == "log_alpha" else self.log_alpha.exp()
        return -(scale * (log_pi.detach() + self.target_entropy)).mean()

    def critic_loss(self, b: dict[str, torch.Tensor],
                    alpha: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Every critic regresses to r + gamma * discount * (target Q - alpha * log pi)."""
        with torch.no_grad():
            next_mu, next_log_std = self.actor(b["next_obs"])
            next_action, next_log_pi = tanh_gaussian_sample(next_mu, next_log_std, self.generator)
            next_q = self.target_q(b["next_obs"], next_action)
            target = b["reward"] + self.gamma * b["discount"] * (next_q - alpha * next_log_pi)
        return critic_regression(self.critic(b["obs"], b["action"]), target)

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The bootstrapped value: mean - target_pessimism * (mean - min) over the target critics;
        1 is the min (clipped double Q, the paper's), 0 the mean."""
        q = self.critic_target(obs, action)
        if self.target_pessimism == 1.0:
            return q.min(0).values  # exactly, not up to rounding
        mean = q.mean(0)
        return mean - self.target_pessimism * (mean - q.min(0).values)

    def actor_loss(self, obs: torch.Tensor, action_pi: torch.Tensor, log_pi: torch.Tensor,
                   alpha: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Maximise min-Q of reparameterised actions plus alpha-weighted entropy."""
        q_pi = self.critic(obs, action_pi).min(0).values
        loss = (alpha * log_pi - q_pi).mean()
        return loss, {"actor_loss": loss.detach(), "entropy": -log_pi.detach().mean()}

    # ---- state -----------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The whole learner state as numpy arrays: networks, optimizers, temperature, RNG."""
        return {**super().state(), "log_alpha": self.log_alpha.detach().cpu().numpy().copy(),
                "alpha_opt": torch_state.optimizer_to_numpy(self.alpha_opt)}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        with torch.no_grad():
            self.log_alpha.copy_(torch.from_numpy(np.array(state["log_alpha"])))
        torch_state.optimizer_from_numpy(self.alpha_opt, state["alpha_opt"])
