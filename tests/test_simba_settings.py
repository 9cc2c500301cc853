"""The switches for the SimBa repository's SAC settings (warm-up actions, orthogonal init, tanh
log-std, update order, temperature loss) do what they say and are off by default."""

import copy
import math

import numpy as np
import pytest
import torch

from conftest import ACT, OBS, assert_same, batch, config_file, tiny
from gac_dmc.agents import GAC, SAC, TD3
from gac_dmc.config import ConfigError, base_config, validate
from gac_dmc.networks import Actor, Critic, DeterministicActor

SIMBA = {"warmup_actions": "uniform", "init": "orthogonal", "log_std_squash": "tanh",
         "log_std_min": -10.0, "update_order": "actor_first", "temperature_loss": "alpha"}


def test_defaults_are_the_authors_settings():
    a = base_config().agent
    assert (a.init, a.log_std_squash, a.update_order, a.temperature_loss) == (
        "default", "clip", "rlkit", "log_alpha")
    assert tiny(SAC).warmup_actions == "policy"  # the authors' rlkit code warms up with it
    assert (a.log_std_min, a.log_std_max) == (-20.0, 2.0)
    head = tiny(SAC).actor.net[-1]
    assert head.weight.abs().max() <= 1e-3 and head.bias.abs().max() <= 1e-3  # rlkit's head


def _gram(weight: torch.Tensor) -> torch.Tensor:
    """W^T W or W W^T, whichever is the smaller square: the identity for a semi-orthogonal W."""
    return weight.T @ weight if weight.shape[0] >= weight.shape[1] else weight @ weight.T


def test_orthogonal_init_has_relu_gain_in_hidden_layers_and_unit_gain_in_heads():
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (16, 16), num_critics=3, init="orthogonal")
    for i, layer in enumerate(critic.layers):
        gain = 1.0 if i == len(critic.layers) - 1 else math.sqrt(2)
        for member in layer.weight:
            eye = torch.eye(min(member.shape))
            torch.testing.assert_close(_gram(member.detach()), gain ** 2 * eye, atol=1e-5, rtol=0)
        assert not layer.bias.any()
        assert not torch.equal(layer.weight[0], layer.weight[1])  # members drawn independently
    for actor in (Actor(OBS, ACT, (16, 16), init="orthogonal"),
                  DeterministicActor(OBS, ACT, (16, 16), init="orthogonal")):
        linears = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
        for i, layer in enumerate(linears):
            gain = 1.0 if i == len(linears) - 1 else math.sqrt(2)
            w = layer.weight.detach()
            torch.testing.assert_close(_gram(w), gain ** 2 * torch.eye(min(w.shape)), atol=1e-5,
                                       rtol=0)
            assert not layer.bias.any()


def test_orthogonal_init_reaches_residual_networks_and_resets():
    agent = tiny(SAC, init="orthogonal", critic_blocks=1, critic_width=12, actor_blocks=1,
                 actor_width=12)
    stem = agent.critic.trunk.stem[0].weight.detach()
    torch.testing.assert_close(_gram(stem[0]), 2.0 * torch.eye(min(stem.shape[1:])), atol=1e-5,
                               rtol=0)
    agent.reset_networks()
    assert not agent.actor.net.head.bias.any()
    head = agent.actor.net.head.weight.detach()
    torch.testing.assert_close(_gram(head), torch.eye(min(head.shape)), atol=1e-5, rtol=0)


@pytest.mark.parametrize("squash", ["clip", "tanh"])
def test_log_std_stays_in_its_bounds(squash):
    actor = Actor(OBS, ACT, (16, 16), log_std_min=-10.0, log_std_max=2.0, log_std_squash=squash)
    with torch.no_grad():
        actor.net[-1].weight.mul_(1e4)  # drive the pre-activations far out of range
        _, log_std = actor(torch.randn(256, OBS))
    assert log_std.min() >= -10.0 and log_std.max() <= 2.0
    if squash == "clip":
        assert {-10.0, 2.0} <= set(log_std.flatten().tolist())  # clipped values hit the bounds
    with torch.no_grad():
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.zero_()
        _, log_std = actor(torch.randn(4, OBS))
    # A zero pre-activation: the clip passes it through; the tanh maps it to the middle, -4.
    assert torch.all(log_std == (0.0 if squash == "clip" else -4.0))


@pytest.mark.parametrize("cls", [SAC, GAC, TD3])
def test_uniform_warmup_actions_ignore_the_policy_and_are_reproducible(cls):
    obs = np.random.default_rng(0).normal(size=OBS).astype(np.float32)

    def warmup_actions(seed, scale_actor=1.0):
        agent = cls(OBS, ACT, hidden_dims=(16, 16), seed=seed, warmup_actions="uniform")
        with torch.no_grad():
            for p in agent.actor.parameters():
                p.mul_(scale_actor)
        return np.stack([agent.act(obs, "warmup")[0] for _ in range(4000)])

    actions = warmup_actions(0)
    assert actions.min() >= -1 and actions.max() <= 1
    np.testing.assert_allclose(actions.mean(0), 0.0, atol=0.05)
    np.testing.assert_allclose(actions.var(0), 1 / 3, atol=0.02)  # U(-1, 1) has variance 1/3
    np.testing.assert_array_equal(actions, warmup_actions(0))
    np.testing.assert_array_equal(actions, warmup_actions(0, scale_actor=50.0))  # policy unused
    assert not np.array_equal(actions, warmup_actions(1))


def _params(module):
    return [p.detach().clone() for p in module.parameters()]


def _equal(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_actor_first_steps_the_actor_before_the_critic_target_uses_it():
    b = batch(np.random.default_rng(3))
    # With the temperature frozen (alpha_lr ~ 0 moves log_alpha by ~1e-12), both orders take the
    # same actor step: gradients of the same loss from the same parameters and sample.
    agents = {order: tiny(SAC, update_order=order, alpha_lr=1e-12) for order in
              ("rlkit", "actor_first")}
    for agent in agents.values():
        agent.update(b)
    rlkit, first = agents["rlkit"], agents["actor_first"]
    assert _equal(_params(rlkit.actor), _params(first.actor))
    # The critics differ only through the actor their targets sample next actions from:
    assert not _equal(_params(rlkit.critic), _params(first.critic))
    # ... so with the actor frozen too, the two orders are the same update.
    frozen = [tiny(SAC, update_order=o, alpha_lr=1e-12, actor_lr=1e-12) for o in
              ("rlkit", "actor_first")]
    for agent in frozen:
        agent.update(b)
    torch.testing.assert_close(_params(frozen[0].critic), _params(frozen[1].critic), atol=1e-6,
                               rtol=0)


def test_alpha_temperature_loss_scales_the_gradient_by_alpha():
    log_pi = torch.randn(64)
    grads = {}
    for loss_name in ("log_alpha", "alpha"):
        agent = tiny(SAC, temperature_loss=loss_name, init_alpha=0.2)
        agent.alpha_loss(log_pi).backward()
        grads[loss_name] = float(agent.log_alpha.grad)
    assert grads["log_alpha"] != 0
    assert grads["alpha"] == pytest.approx(0.2 * grads["log_alpha"], rel=1e-5)


def test_simba_settings_update_and_round_trip_their_state():
    agent = tiny(GAC, **SIMBA)
    rng = np.random.default_rng(0)
    for _ in range(3):
        metrics = agent.update(batch(rng))
    assert all(np.isfinite(v) for v in metrics.values())
    clone = tiny(GAC, **SIMBA)
    clone.load_state(copy.deepcopy(agent.state()))
    b = batch(rng)
    assert agent.update(b) == clone.update(b)
    assert_same(agent.state(), clone.state())


@pytest.mark.parametrize("field, value, message", [
    ("warmup_actions", "random", "config.agent.warmup_actions must be one of policy, uniform"),
    ("init", "xavier", "config.agent.init must be one of default, orthogonal"),
    ("log_std_squash", "sigmoid", "config.agent.log_std_squash must be one of clip, tanh"),
    ("update_order", "critic_first", "config.agent.update_order must be one of rlkit, "
                                     "actor_first"),
    ("temperature_loss", "beta", "config.agent.temperature_loss must be one of log_alpha, alpha"),
    ("log_std_min", 3.0, "config.agent.log_std_min must be below log_std_max"),
])
def test_invalid_settings_are_rejected(field, value, message):
    config = base_config()
    config.agent[field] = value
    with pytest.raises(ConfigError, match=message):
        validate(config)


def test_simba_settings_config_switches_them_all():
    config = config_file("simba_settings").get_config("cheetah-run")
    validate(config)
    assert {k: config.agent[k] for k in SIMBA} == SIMBA and config.agent.log_std_max == 2.0
    defaults = base_config("cheetah-run").to_dict()
    for k in SIMBA:
        del defaults["agent"][k]
    changed = config.to_dict()
    for k in SIMBA:
        del changed["agent"][k]
    assert changed == defaults  # nothing else differs from the paper's settings
