"""Optimistic Actor-Critic (Ciosek et al., 2019): SAC's trainer, exploring around a mean shifted
up the gradient of an upper confidence bound on Q."""

from __future__ import annotations

import math

import torch

from gac_dmc.agents.sac import SAC
from gac_dmc.networks import Critic, tanh_gaussian_sample


def optimistic_mean(obs: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, critic: Critic,
                    beta_ub: float, delta: float) -> torch.Tensor:
    """mu_E = mu + sqrt(2 delta) Sigma g / ||g||_Sigma, g = grad of Q_UB at tanh(mu) w.r.t. mu.

    Q_UB = mean + beta_ub * mean absolute deviation of the critics, for two critics
    (Q1 + Q2) / 2 + beta_ub * |Q1 - Q2| / 2.
    """
    with torch.inference_mode(False), torch.enable_grad():
        # Clones leave inference mode so that autograd may record them.
        obs, mu, sigma = obs.clone(), mu.clone().requires_grad_(True), sigma.clone()
        q = critic(obs, torch.tanh(mu))
        q_mean = q.mean(0)
        q_ub = q_mean + beta_ub * (q - q_mean).abs().mean(0)
        (g,) = torch.autograd.grad(q_ub.sum(), mu)
        variance = sigma.pow(2)
        norm = (g.pow(2) * variance).sum(-1, keepdim=True).sqrt()
        return (mu + math.sqrt(2.0 * delta) * variance * g / (norm + 1e-5)).detach()


class OAC(SAC):
    """SAC acting in training with tanh(N(mu_E, sigma)); evaluation and learning are SAC's."""

    def __init__(self, obs_dim: int, act_dim: int, *, beta_ub: float = 4.66, delta: float = 23.53,
                 **sac_kwargs):
        super().__init__(obs_dim, act_dim, **sac_kwargs)
        self.beta_ub, self.delta = beta_ub, delta

    def explore(self, obs: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor,
                step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """OAC explores with its policy's std around the optimistically shifted mean."""
        mu_e = optimistic_mean(obs, mu, log_std.exp(), self.critic, self.beta_ub, self.delta)
        return tanh_gaussian_sample(mu_e, log_std, self.generator)[0], {
            "oac_shift": float((mu_e - mu).norm())}
