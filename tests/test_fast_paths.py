"""The fast learner paths (critic ensemble as one batched matmul, fused Adam) compute what a
straightforward implementation computes, to float tolerance."""

import copy
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

from conftest import HANG_GUARD_S, REPO
from gac_dmc import torch_state
from gac_dmc.adam import Adam
from gac_dmc.agents import SAC
from gac_dmc.networks import tanh_gaussian_sample

OBS, ACT, HIDDEN = 7, 3, (32, 32)


def plain_critics(ensemble):
    """Each ensemble member as an ordinary nn.Sequential of nn.Linear, with the same weights."""
    critics = []
    for member in range(ensemble.num_critics):
        layers = []
        for i, layer in enumerate(ensemble.layers):
            linear = nn.Linear(*layer.weight.shape[1:])
            with torch.no_grad():
                linear.weight.copy_(layer.weight[member].T)
                linear.bias.copy_(layer.bias[member, 0])
            layers += [linear] + ([nn.ReLU()] if i < len(ensemble.layers) - 1 else [])
        critics.append(nn.Sequential(*layers))
    return critics


def batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    return {"obs": torch.tensor(rng.normal(size=(n, OBS)), dtype=torch.float32),
            "action": torch.tensor(rng.uniform(-1, 1, (n, ACT)), dtype=torch.float32),
            "reward": torch.tensor(rng.uniform(size=n), dtype=torch.float32),
            "discount": torch.tensor(rng.integers(0, 2, n), dtype=torch.float32),
            "next_obs": torch.tensor(rng.normal(size=(n, OBS)), dtype=torch.float32)}


def test_ensemble_critic_loss_and_gradients_match_separate_critics():
    agent = SAC(OBS, ACT, hidden_dims=HIDDEN, seed=3)
    b = batch()
    alpha = torch.tensor(0.3)
    generator_state = agent.generator.get_state()
    loss, _ = agent.critic_loss(b, alpha)
    grads = torch.autograd.grad(loss, list(agent.critic.parameters()))

    online, target = plain_critics(agent.critic), plain_critics(agent.critic_target)
    g = torch.Generator().manual_seed(0)
    g.set_state(generator_state)
    with torch.no_grad():
        mu, log_std = agent.actor(b["next_obs"])
        next_a, next_logp = tanh_gaussian_sample(mu, log_std, g)
        x_next = torch.cat([b["next_obs"], next_a], -1)
        next_q = torch.minimum(target[0](x_next), target[1](x_next)).squeeze(-1)
        y = b["reward"] + 0.99 * b["discount"] * (next_q - alpha * next_logp)
    x = torch.cat([b["obs"], b["action"]], -1)
    ref_loss = sum(nn.functional.mse_loss(c(x).squeeze(-1), y) for c in online)
    torch.testing.assert_close(loss, ref_loss)
    ref_grads = [torch.autograd.grad(ref_loss, list(c.parameters()), retain_graph=True)
                 for c in online]
    weight_grads, bias_grads = grads[0::2], grads[1::2]
    for member in range(2):
        for layer in range(len(HIDDEN) + 1):
            torch.testing.assert_close(weight_grads[layer][member].T,
                                       ref_grads[member][2 * layer], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(bias_grads[layer][member, 0],
                                       ref_grads[member][2 * layer + 1], rtol=1e-5, atol=1e-6)


def test_actor_loss_and_gradients_match_separate_critics():
    agent = SAC(OBS, ACT, hidden_dims=HIDDEN, seed=4)
    b = batch(seed=1)
    alpha = torch.tensor(0.7)
    state = agent.generator.get_state()
    mu, log_std = agent.actor(b["obs"])
    action, log_pi = tanh_gaussian_sample(mu, log_std, agent.generator)
    loss, _ = agent.actor_loss(b["obs"], action, log_pi, alpha)
    grads = torch.autograd.grad(loss, list(agent.actor.parameters()))

    online = plain_critics(agent.critic)
    reference_actor = copy.deepcopy(agent.actor)
    g = torch.Generator().manual_seed(0)
    g.set_state(state)
    mu, log_std = reference_actor(b["obs"])
    action, log_pi = tanh_gaussian_sample(mu, log_std, g)
    x = torch.cat([b["obs"], action], -1)
    ref_loss = (alpha * log_pi - torch.minimum(online[0](x), online[1](x)).squeeze(-1)).mean()
    torch.testing.assert_close(loss, ref_loss)
    for fast, ref in zip(grads, torch.autograd.grad(ref_loss, list(reference_actor.parameters()))):
        torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("weight_decay", [0.0, 0.5])
def test_adam_is_torch_optims_fused_adam_bit_for_bit_and_close_to_plain_adam(weight_decay):
    torch.manual_seed(0)
    params = [torch.randn(5, 4, requires_grad=True), torch.randn(4, requires_grad=True),
              torch.randn(3, requires_grad=True)]
    copies = [[p.detach().clone().requires_grad_(True) for p in params] for _ in range(2)]
    ours = Adam(params, 3e-4, weight_decay)
    kind = torch.optim.AdamW if weight_decay else torch.optim.Adam
    fused = kind(copies[0], lr=3e-4, weight_decay=weight_decay, fused=True)
    plain = kind(copies[1], lr=3e-4, weight_decay=weight_decay, foreach=False, fused=False)
    for step in range(5):
        grads = [torch.randn_like(p) for p in params]
        grads[2] = None if step < 2 else grads[2]  # a parameter without gradients is left alone
        for group in (params, *copies):
            for p, g in zip(group, grads):
                p.grad = None if g is None else g.clone()
        for opt in (ours, fused, plain):
            opt.step()
    for p, q, r in zip(params, *copies):
        assert torch.equal(p, q)
        torch.testing.assert_close(p, r)
    for i, p in enumerate(copies[0]):
        assert {k: torch.equal(v, fused.state[p][k]) for k, v in ours.state[i].items()} == {
            "step": True, "exp_avg": True, "exp_avg_sq": True}
    assert int(ours.state[2]["step"]) == 3


def test_a_state_saved_through_torch_optim_restores_and_steps_on_identically():
    torch.manual_seed(1)
    params = [torch.randn(5, 4, requires_grad=True), torch.randn(4, requires_grad=True)]
    theirs = [p.detach().clone().requires_grad_(True) for p in params]
    reference = torch.optim.AdamW(theirs, lr=3e-4, weight_decay=0.1, fused=True)
    grads = [[torch.randn_like(p) for p in params] for _ in range(4)]

    def step(opt, group, gradients):
        for p, g in zip(group, gradients):
            p.grad = g.clone()
        opt.step()

    for g in grads[:2]:
        step(reference, theirs, g)
    # as checkpoints written through torch.optim hold it
    saved = {str(i): {k: v.numpy().copy() for k, v in slots.items()}
             for i, slots in reference.state_dict()["state"].items()}
    with torch.no_grad():
        for p, q in zip(params, theirs):
            p.copy_(q)
    ours = Adam(params, 3e-4, weight_decay=0.1)
    torch_state.optimizer_from_numpy(ours, saved)
    for g in grads[2:]:
        step(reference, theirs, g)
        step(ours, params, g)
    assert all(torch.equal(p, q) for p, q in zip(params, theirs))
    del saved["1"]["step"]
    with pytest.raises(ValueError, match="fits no parameter"):
        torch_state.optimizer_from_numpy(Adam(params, 3e-4), saved)


@pytest.mark.slow
def test_training_loads_no_compiler_stack():
    """A torch.optim optimizer imports torch._dynamo when it is built: seconds at every start."""
    code = ("import sys, numpy as np\n"
            "from gac_dmc.agents import make_agent\n"
            "from gac_dmc.config import base_config\n"
            "config = base_config().agent\n"
            "config.hidden_dims = (8, 8)\n"
            "agent = make_agent(config, 3, 2, device='cpu', seed=0)\n"
            "rng = np.random.default_rng(0)\n"
            "b = {'obs': rng.normal(size=(4, 3)), 'action': rng.uniform(-1, 1, (4, 2)),\n"
            "     'reward': rng.normal(size=4), 'discount': np.ones(4),\n"
            "     'next_obs': rng.normal(size=(4, 3))}\n"
            "agent.update({k: np.asarray(v, np.float32) for k, v in b.items()})\n"
            "agent.state()\n"
            "assert 'torch._dynamo' not in sys.modules\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr


def test_bf16_autocast_is_off_by_default_and_close_to_fp32_when_on():
    fp32, bf16 = SAC(OBS, ACT, hidden_dims=HIDDEN, seed=5), SAC(OBS, ACT, hidden_dims=HIDDEN,
                                                               seed=5, bf16=True)
    assert not fp32.bf16
    b = batch(seed=2)
    alpha = torch.tensor(0.5)
    with bf16.autocast():
        low, _ = bf16.critic_loss(b, alpha)
        hidden = bf16.critic.layers[0](torch.zeros(2, 4, OBS + ACT))
    reference, _ = fp32.critic_loss(b, alpha)
    with bf16.autocast():
        mu, log_std = bf16.actor(b["obs"])
        _, log_pi = tanh_gaussian_sample(mu, log_std, bf16.generator)
    assert hidden.dtype == mu.dtype == torch.bfloat16
    assert low.dtype == log_pi.dtype == torch.float32
    torch.testing.assert_close(low, reference, rtol=0.05, atol=0.0)
