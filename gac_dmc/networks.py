"""Actor and critic networks: tanh-Gaussian and deterministic actors, an ensemble of Q critics."""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F


class EnsembleLinear(nn.Module):
    """E independent linear layers applied as one batched matmul: [E, B, in] -> [E, B, out]."""

    def __init__(self, num_members: int, in_dim: int, out_dim: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default initialisation, per member
        self.weight = nn.Parameter(torch.empty(num_members, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.weight.shape[-1] == 1:  # a Q head: on CPU, bmm with one output column is 4x slower
            return (x * self.weight.mT).sum(-1, keepdim=True) + self.bias
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleLayerNorm(nn.Module):
    """Layer normalisation over features with a learned scale and shift per ensemble member."""

    def __init__(self, num_members: int, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(num_members, 1, dim))
        self.bias = nn.Parameter(torch.zeros(num_members, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:]) * self.weight + self.bias


class ResidualTrunk(nn.Module):
    """BRO-style body, [E, B, in] -> [E, B, width]: Linear-LayerNorm-ReLU, then `num_blocks` of
    x + LayerNorm(Linear(ReLU(LayerNorm(Linear(x)))))."""

    def __init__(self, num_members: int, in_dim: int, width: int, num_blocks: int):
        super().__init__()
        self.stem = nn.Sequential(EnsembleLinear(num_members, in_dim, width),
                                  EnsembleLayerNorm(num_members, width), nn.ReLU())
        self.blocks = nn.ModuleList(
            nn.Sequential(EnsembleLinear(num_members, width, width),
                          EnsembleLayerNorm(num_members, width), nn.ReLU(),
                          EnsembleLinear(num_members, width, width),
                          EnsembleLayerNorm(num_members, width))
            for _ in range(num_blocks))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        for block in self.blocks:
            x = x + block(x)
        return x


class Critic(nn.Module):
    """num_critics Q(s, a) networks evaluated together; returns Q values of shape [num_critics, B].

    num_blocks = 0 is the paper's ReLU MLP of hidden_dims; otherwise a residual trunk of `width`.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dims: Sequence[int], num_critics: int,
                 num_blocks: int = 0, width: int = 512, init: str = "default"):
        super().__init__()
        self.num_critics = num_critics
        in_dim = obs_dim + act_dim
        if num_blocks:
            self.trunk = ResidualTrunk(num_critics, in_dim, width, num_blocks)
            dims = [width, 1]
        else:
            self.trunk, dims = None, [in_dim, *hidden_dims, 1]
        self.layers = nn.ModuleList(
            EnsembleLinear(num_critics, d_in, d_out) for d_in, d_out in zip(dims[:-1], dims[1:]))
        if init == "orthogonal":
            orthogonal_init_(self, head=self.layers[-1])
        elif init == "rlkit":
            rlkit_init_(self, head=self.layers[-1], head_bound=3e-3)  # rlkit Mlp's init_w

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], dim=-1).expand(self.num_critics, -1, -1)
        if self.trunk is not None:
            x = self.trunk(x)
        for layer in self.layers[:-1]:
            x = F.relu(layer(x))
        return self.layers[-1](x).squeeze(-1)


class ResidualMLP(nn.Module):
    """One network (not an ensemble): a residual trunk of `width` and a linear output layer."""

    def __init__(self, in_dim: int, width: int, num_blocks: int, out_dim: int):
        super().__init__()
        self.trunk = ResidualTrunk(1, in_dim, width, num_blocks)
        self.head = nn.Linear(width, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x.unsqueeze(0)).squeeze(0))


def orthogonal_init_(network: nn.Module, head: nn.Module) -> None:
    """The SimBa repository's SAC initialisation: orthogonal weights with gain sqrt(2) (for ReLU)
    in hidden layers and 1 in the output layer, zero biases; per member in an ensemble."""
    with torch.no_grad():
        for layer in network.modules():
            if not isinstance(layer, (nn.Linear, EnsembleLinear)):
                continue
            gain = 1.0 if layer is head else math.sqrt(2.0)
            for weight in (layer.weight if isinstance(layer, EnsembleLinear) else [layer.weight]):
                nn.init.orthogonal_(weight, gain)
            layer.bias.zero_()


def rlkit_init_(network: nn.Module, head: nn.Module, head_bound: float) -> None:
    """rlkit's init, as the authors ran it: hidden weights U(+-1/sqrt(output width)) (its
    `fanin_init` on torch's [out, in]), biases 0.1, the output layer U(+-head_bound)."""
    with torch.no_grad():
        for layer in network.modules():
            if not isinstance(layer, (nn.Linear, EnsembleLinear)):
                continue
            if layer is head:
                layer.weight.uniform_(-head_bound, head_bound)
                layer.bias.uniform_(-head_bound, head_bound)
                continue
            out_dim = layer.weight.shape[-1 if isinstance(layer, EnsembleLinear) else 0]
            bound = 1.0 / math.sqrt(out_dim)
            layer.weight.uniform_(-bound, bound)
            layer.bias.fill_(0.1)


def mlp(in_dim: int, hidden_dims: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear-ReLU layers of hidden_dims and a linear output layer: the actors' shared body."""
    dims = [in_dim, *hidden_dims]
    layers: list[nn.Module] = []
    for d_in, d_out in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(d_in, d_out), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(dims[-1], out_dim))


def actor_net(obs_dim: int, hidden_dims: Sequence[int], out_dim: int, num_blocks: int,
              width: int) -> nn.Module:
    """The paper's MLP of hidden_dims (num_blocks = 0) or a residual network of `width`."""
    if num_blocks:
        return ResidualMLP(obs_dim, width, num_blocks, out_dim)
    return mlp(obs_dim, hidden_dims, out_dim)


class Actor(nn.Module):
    """Network giving the pre-tanh mean and log-std of a diagonal Gaussian policy.

    The log-std is clipped to [log_std_min, log_std_max] (rlkit) or squashed into it by a tanh
    (log_std_squash="tanh", the SimBa repository's SAC).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dims: Sequence[int],
                 num_blocks: int = 0, width: int = 256, init: str = "default",
                 log_std_min: float = -20.0, log_std_max: float = 2.0,
                 log_std_squash: str = "clip"):
        super().__init__()
        self.net = actor_net(obs_dim, hidden_dims, 2 * act_dim, num_blocks, width)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.log_std_squash = log_std_squash
        head = self.net.head if num_blocks else self.net[-1]
        if init == "orthogonal":
            orthogonal_init_(self, head)
        elif init == "rlkit":
            rlkit_init_(self, head, head_bound=1e-3)  # the authors' TanhGaussianPolicy init_w
        else:
            nn.init.uniform_(head.weight, -1e-3, 1e-3)  # as the authors' (rlkit) policy head
            nn.init.uniform_(head.bias, -1e-3, 1e-3)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        if self.log_std_squash == "tanh":
            span = self.log_std_max - self.log_std_min
            return mu, self.log_std_min + 0.5 * span * (1.0 + torch.tanh(log_std))
        return mu, log_std.clamp(self.log_std_min, self.log_std_max)


class DeterministicActor(nn.Module):
    """The same network giving one action tanh(net(obs)) in [-1, 1], as TD3's policy."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_dims: Sequence[int],
                 num_blocks: int = 0, width: int = 256, init: str = "default"):
        super().__init__()
        self.net = actor_net(obs_dim, hidden_dims, act_dim, num_blocks, width)
        head = self.net.head if num_blocks else self.net[-1]
        if init == "orthogonal":
            orthogonal_init_(self, head)
        elif init == "rlkit":
            rlkit_init_(self, head, head_bound=3e-3)  # rlkit's TanhMlpPolicy (Mlp's init_w)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


def tanh_gaussian_sample(mu: torch.Tensor, log_std: torch.Tensor,
                         generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised tanh(N(mu, std)) sample and its log-probability, summed over dimensions;
    in fp32 even when the actor ran under bf16 autocast."""
    mu, log_std = mu.float(), log_std.float()
    noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
    pre_tanh = mu + log_std.exp() * noise
    log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    # log|d tanh(u)/du| = log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), stable for large |u|.
    log_prob = log_prob - (2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))).sum(-1)
    return torch.tanh(pre_tanh), log_prob
