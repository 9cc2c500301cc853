"""Greedy Actor-Critic: SAC's trainer, exploring with the greedy policy pi_E of Chen et al. (2023).

The paper's ablations are switches of one agent: which critic scores pi_E's candidates
(`q_choice`), whether they are re-weighted at all (`greedy`), and SAC's: the target's min
(`target_pessimism` 1, or 0 for the mean) and the number of critics (`num_critics`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from gac_dmc.agents import CHOICES
from gac_dmc.agents.sac import SAC
from gac_dmc.networks import Critic


def beta_t(beta: float, step: int, epoch_env_steps: int) -> float:
    """The paper's schedule beta_t = beta * (epoch + 1), epochs counted after warm-up."""
    return beta * (step // epoch_env_steps + 1)


def choose_q(q: torch.Tensor, q_choice: str, generator: torch.Generator) -> torch.Tensor:
    """One value per action from the critics' [num_critics, N]; "random" draws one critic for all."""
    if q_choice == "random":
        return q[torch.randint(q.shape[0], (), generator=generator, device=q.device)]
    if q_choice == "mean":
        return q.mean(0)
    return getattr(q, q_choice)(0).values


def pi_e_candidates(mu: torch.Tensor, sigma: torch.Tensor, num_samples: int, sample_range: float,
                    generator: torch.Generator) -> torch.Tensor:
    """[num_samples, A] actions, each dimension uniform in tanh([mu - s_r sigma, mu + s_r sigma])."""
    u = torch.rand((num_samples, mu.shape[-1]), generator=generator, device=mu.device,
                   dtype=mu.dtype)
    return torch.tanh(mu + sample_range * sigma * (2.0 * u - 1.0))


def pi_e_log_weights(q_max: torch.Tensor, beta_t: float) -> torch.Tensor:
    """pi_E's log-probabilities of its candidates, log softmax(beta_t * q_max)."""
    scores = beta_t * q_max
    if not torch.isfinite(scores).all():  # torch.multinomial would fail with a bare RuntimeError
        raise FloatingPointError(f"pi_E's candidate score became {scores[~scores.isfinite()][0]}")
    return torch.log_softmax(scores, dim=0)


@torch.no_grad()
def greedy_exploration(obs: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, critic: Critic,
                       beta_t: float, num_samples: int, sample_range: float,
                       generator: torch.Generator, q_choice: str = "max"
                       ) -> tuple[torch.Tensor, dict[str, float]]:
    """pi_E: draw num_samples candidates uniformly within sample_range sigmas of the pre-tanh mean,
    score them with beta_t * max(Q1, Q2) and sample one from the softmax of the scores.

    obs, mu, sigma are [1, .]; returns the chosen action [1, A] and diagnostics.
    """
    candidates = pi_e_candidates(mu, sigma, num_samples, sample_range, generator)
    q_max = choose_q(critic(obs.expand(num_samples, -1), candidates), q_choice, generator)
    log_weights = pi_e_log_weights(q_max, beta_t)
    index = torch.multinomial(log_weights.exp(), 1, generator=generator)
    info = {
        "pi_e_entropy": float(-(log_weights.exp() * log_weights).sum()),
        "pi_e_rank": float((q_max > q_max[index]).sum()),  # 0 = the best-scored candidate
        "beta_t": beta_t,
    }
    return candidates[index], info


class GAC(SAC):
    """SAC plus pi_E for acting in training; evaluation and learning are SAC's."""

    def __init__(self, obs_dim: int, act_dim: int, *, num_samples: int = 32,
                 sample_range: float = 7.0, beta: float = 1.0, epoch_env_steps: int = 1000,
                 q_choice: str = "max", greedy: bool = True, pi_e_from: str = "warmup",
                 **sac_kwargs):
        super().__init__(obs_dim, act_dim, **sac_kwargs)
        for name, value in (("q_choice", q_choice), ("pi_e_from", pi_e_from)):
            if value not in CHOICES[name]:
                raise ValueError(f"{name} must be one of {CHOICES[name]}, got {value!r}")
        self.num_samples, self.sample_range = num_samples, sample_range
        self.beta, self.epoch_env_steps = beta, epoch_env_steps
        self.q_choice, self.greedy, self.pi_e_from = q_choice, greedy, pi_e_from
        self.rewarded = pi_e_from == "warmup"  # pi_E may start
        self.pi_e_start = 0 if self.rewarded else -1  # step argument of its first action; -1: none yet

    def explore(self, obs: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor,
                step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """GAC explores with pi_E (greedy_exploration); with pi_e_from=reward, as SAC until the
        critics have trained on a reward."""
        if not self.rewarded:
            return super().explore(obs, mu, log_std, step)
        if self.pi_e_start < 0:
            self.pi_e_start = step
        return greedy_exploration(obs, mu, log_std.exp(), self.critic, self.beta_at(step),
                                  self.num_samples, self.sample_range, self.generator,
                                  self.q_choice)

    def beta_at(self, step: int) -> float:
        """pi_E's beta_t `step` env steps after warm-up, counted from pi_E's first action (from
        the warm-up's end where that is not known, as in a policy checkpoint of pi_e_from=reward);
        without re-weighting (greedy=False) 0, which makes pi_E uniform over its candidates."""
        if not self.greedy:
            return 0.0
        return beta_t(self.beta, step - max(self.pi_e_start, 0), self.epoch_env_steps)

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        if not self.rewarded:
            paid = batch["reward"] != 0
            if "continues" in batch:  # n-step windows: only their transitions in the episode
                paid &= batch["continues"]
            self.rewarded = bool(paid.any())  # this update is the critics' first on a reward
        return super().update(batch)

    def state(self) -> dict[str, Any]:
        if self.pi_e_from == "warmup":  # the paper's state, unchanged
            return super().state()
        return {**super().state(), "rewarded": self.rewarded, "pi_e_start": self.pi_e_start}

    def load_exploration_state(self, state: dict[str, Any]) -> None:
        if self.pi_e_from == "reward":
            self.rewarded, self.pi_e_start = bool(state["rewarded"]), int(state["pi_e_start"])
