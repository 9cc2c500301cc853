"""Adam and AdamW steps by torch's fused kernels, called directly rather than through torch.optim.

torch.optim imports torch's compiler stack the first time an optimizer is built (seconds at every
trainer start), and regroups the tensors by device and dtype at every step; an agent's optimizer
has one group on one device. The arithmetic is torch.optim.Adam(fused=True)'s, bit for bit, and
the state keeps its layout (per parameter index: `step`, `exp_avg`, `exp_avg_sq`), so checkpoints
written through torch.optim restore here.
"""

from __future__ import annotations

from typing import Iterable

import torch


class Adam:
    """Adam with torch's defaults (betas 0.9 and 0.999, eps 1e-8); AdamW's decoupled decay where
    weight_decay > 0. A parameter's moments start at its first step with a gradient."""

    def __init__(self, params: Iterable[torch.Tensor], lr: float, weight_decay: float = 0.0):
        self.params = list(params)
        self.lr, self.weight_decay = lr, weight_decay
        self.state: dict[int, dict[str, torch.Tensor]] = {}

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        live = [(i, p) for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        for i, p in live:
            if i not in self.state:
                self.state[i] = {"step": torch.zeros((), dtype=torch.float32, device=p.device),
                                 "exp_avg": torch.zeros_like(p), "exp_avg_sq": torch.zeros_like(p)}
        slots = [self.state[i] for i, _ in live]
        steps = [s["step"] for s in slots]
        torch._foreach_add_(steps, 1)
        kernel = torch._fused_adamw_ if self.weight_decay else torch._fused_adam_
        kernel([p for _, p in live], [p.grad for _, p in live], [s["exp_avg"] for s in slots],
               [s["exp_avg_sq"] for s in slots], [], steps, amsgrad=False, lr=self.lr,
               beta1=0.9, beta2=0.999, weight_decay=self.weight_decay, eps=1e-8, maximize=False,
               grad_scale=None, found_inf=None)

    def load_state(self, state: dict[int, dict[str, torch.Tensor]]) -> None:
        """Per-parameter slots as `state` holds them, moved to each parameter's device and dtype."""
        for i, slots in state.items():
            if not 0 <= i < len(self.params) or set(slots) != {"step", "exp_avg", "exp_avg_sq"} \
                    or tuple(slots["step"].shape) != () or any(
                        tuple(slots[k].shape) != tuple(self.params[i].shape)
                        for k in ("exp_avg", "exp_avg_sq")):
                raise ValueError(f"optimizer state for parameter {i} fits no parameter of this "
                                 "agent: the checkpoint comes from another config")
        self.state = {
            i: {k: v.to(self.params[i].device,
                        torch.float32 if k == "step" else self.params[i].dtype).clone()
                for k, v in slots.items()}
            for i, slots in state.items()}
