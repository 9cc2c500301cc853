"""Random Reward Shift (Sun et al., 2022): TD3 with one twin-critic head per reward shift b_k; the
actor follows one head, redrawn uniformly now and then. Shifts never touch evaluation."""

from __future__ import annotations

from typing import Any, Sequence

import torch

from gac_dmc.agents.td3 import TD3


class RRS(TD3):
    """TD3 whose critics form len(reward_shifts) heads of num_critics; head k learns r + b_k."""

    def __init__(self, obs_dim: int, act_dim: int, *,
                 reward_shifts: Sequence[float] = (-0.5, 0.0, 0.5), redraw_env_steps: int = 1000,
                 num_critics: int = 2, **td3_kwargs):
        super().__init__(obs_dim, act_dim, num_critics=num_critics * len(reward_shifts),
                         **td3_kwargs)
        self.num_heads, self.redraw_env_steps = len(reward_shifts), redraw_env_steps
        self.reward_shifts = torch.tensor(reward_shifts, device=self.device, dtype=torch.float32)
        self.head, self.drawn_at = self.draw_head(), 0

    def draw_head(self) -> int:
        """A head drawn uniformly; with one head, no draw, so one shift of 0 is TD3 bit for bit."""
        if self.num_heads == 1:
            return 0
        return int(torch.randint(self.num_heads, (), generator=self.generator, device=self.device))

    def on_episode_end(self, env_steps: int) -> None:
        """Redraws the followed head at the first episode end redraw_env_steps after the last."""
        if env_steps - self.drawn_at >= self.redraw_env_steps:
            self.head, self.drawn_at = self.draw_head(), env_steps

    def heads(self, q: torch.Tensor) -> torch.Tensor:
        """[num_heads * n, B] critic values as [num_heads, n, B]."""
        return q.view(self.num_heads, -1, q.shape[-1])

    def td_target(self, reward: torch.Tensor, discount: torch.Tensor,
                  next_q: torch.Tensor) -> torch.Tensor:
        """Head k's target, for each of its critics: r + b_k + gamma * discount * the min over
        head k's own target critics."""
        head_q = self.heads(next_q)
        target = (reward + self.reward_shifts[:, None]
                  + self.gamma * discount * head_q.min(1).values)
        return target[:, None, :].expand_as(head_q).reshape(next_q.shape)

    def task_q(self, q: torch.Tensor) -> torch.Tensor:
        """Critic values on the task's scale: head k learns the return of r + b_k, the task's
        return plus b_k / (1 - gamma)."""
        shift = self.reward_shifts[:, None, None] / (1.0 - self.gamma)
        return (self.heads(q) - shift).reshape(q.shape)

    def critic_groups(self) -> list[str]:
        per_head = self.critic.num_critics // self.num_heads
        return [f"shift {b:+g}" for b in self.reward_shifts.tolist() for _ in range(per_head)]

    def actor_q(self, q: torch.Tensor) -> torch.Tensor:
        """The followed head's first critic: the value the actor climbs."""
        return self.heads(q)[self.head, 0]

    def state(self) -> dict[str, Any]:
        return {**super().state(), "head": self.head, "drawn_at": self.drawn_at}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.head, self.drawn_at = int(state["head"]), int(state["drawn_at"])
