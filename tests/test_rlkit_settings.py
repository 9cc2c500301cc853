"""The switches that undo our departures from the authors' rlkit code (rlkit init, independent
target critics, update blocks) do what they say, are refused when invalid, and leave the default
agent exactly as it was."""

import hashlib
import math

import numpy as np
import pytest
import torch

from conftest import ACT, OBS, tiny
from gac_dmc.agents import AGENTS, GAC, RRS, SAC, TD3, agent_class
from gac_dmc.config import ConfigError, base_config, validate
from gac_dmc.networks import Actor, Critic, DeterministicActor


def _digest(tree: dict) -> str:
    """A fingerprint of a saved agent tree: every array's key, dtype, shape and bytes."""
    h = hashlib.sha256()

    def walk(t: dict, prefix: str) -> None:
        for key in sorted(t):
            if isinstance(t[key], dict):
                walk(t[key], f"{prefix}{key}/")
            else:
                a = np.asarray(t[key])
                h.update(f"{prefix}{key}:{a.dtype}:{a.shape}".encode())
                h.update(a.tobytes())

    walk(tree, "")
    return h.hexdigest()[:16]


def test_default_initial_states_are_unchanged():
    """The tiny agents' initial states as gac_dmc built them before these switches existed
    (torch 2.13's CPU generator): a change here changes every default run."""
    assert {name: _digest(tiny(agent_class(name)).state()) for name in AGENTS} == {
        "gac": "a794ccf4d80bf2c5", "sac": "a794ccf4d80bf2c5", "oac": "a794ccf4d80bf2c5",
        "td3": "6214cb4f230e958e", "rrs": "d895ac633b7370ce"}
    a = base_config()
    assert (a.update_schedule, a.agent.init, a.agent.target_init) == (
        "interleaved", "default", "copy")


def _same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def _disjoint(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(not torch.equal(x, y) for x, y in zip(a.state_dict().values(),
                                                     b.state_dict().values()))


@pytest.mark.parametrize("cls", [SAC, GAC, TD3, RRS])
def test_target_critics_are_copies_or_drawn_independently_from_the_seed(cls):
    copied, independent = tiny(cls), tiny(cls, target_init="independent")
    assert _same(copied.critic_target, copied.critic)
    assert _disjoint(independent.critic_target, independent.critic)
    # The online networks are drawn first, as before; the targets after them, from the same seed.
    assert _same(independent.actor, copied.actor) and _same(independent.critic, copied.critic)
    assert _same(tiny(cls, target_init="independent").critic_target, independent.critic_target)
    assert not independent.critic_target.layers[0].weight.requires_grad
    independent.reset_networks()
    copied.reset_networks()
    assert _disjoint(independent.critic_target, independent.critic)
    assert _same(copied.critic_target, copied.critic)
    if isinstance(independent, TD3):  # the target actor stays a copy either way
        assert _same(independent.actor_target, independent.actor)


def test_independent_targets_are_pulled_in_by_the_soft_updates():
    agent = tiny(SAC, target_init="independent", tau=0.5)
    gap = [(t - o).abs().max() for t, o in zip(agent.critic_target.parameters(),
                                               agent.critic.parameters())]
    agent.soft_update(agent.critic_target, agent.critic)
    for before, (t, o) in zip(gap, zip(agent.critic_target.parameters(),
                                       agent.critic.parameters())):
        torch.testing.assert_close((t - o).abs().max(), 0.5 * before)


def _check_rlkit_layers(weights: list[torch.Tensor], biases: list[torch.Tensor],
                        head_bound: float) -> None:
    """Hidden weights within 1/sqrt(output width) and filling it, biases 0.1; the head within
    head_bound. Weights are [.., out, in] (nn.Linear) or [E, in, out] (EnsembleLinear) as given."""
    for i, (w, b) in enumerate(zip(weights, biases)):
        if i == len(weights) - 1:
            assert w.abs().max() <= head_bound and b.abs().max() <= head_bound
            assert w.abs().max() > 0.5 * head_bound  # drawn, not zero
        else:
            bound = 1.0 / math.sqrt(w.shape[-2])  # rows here: the output width
            assert w.abs().max() <= bound and w.abs().max() > 0.9 * bound
            assert torch.all(b == 0.1)


def test_rlkit_init_bounds_hidden_weights_by_the_output_width_and_sets_biases():
    """Widths 64 then 32: the second layer's bound 1/sqrt(32) exceeds its true fan-in's
    1/sqrt(64), so the weights reaching past 0.9/sqrt(32) show rlkit's dimension."""
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (64, 32), num_critics=3, init="rlkit")
    for member in range(3):
        _check_rlkit_layers([layer.weight[member].detach().T for layer in critic.layers],
                            [layer.bias[member].detach() for layer in critic.layers], 3e-3)
    assert not torch.equal(critic.layers[0].weight[0], critic.layers[0].weight[1])
    for actor, head_bound in ((Actor(OBS, ACT, (64, 32), init="rlkit"), 1e-3),
                              (DeterministicActor(OBS, ACT, (64, 32), init="rlkit"), 3e-3)):
        linears = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
        _check_rlkit_layers([m.weight.detach() for m in linears],
                            [m.bias.detach() for m in linears], head_bound)


def test_rlkit_init_reaches_residual_networks_and_resets():
    agent = tiny(SAC, init="rlkit", critic_blocks=1, critic_width=12, actor_blocks=1,
                 actor_width=12)
    assert torch.all(agent.critic.trunk.stem[0].bias == 0.1)
    agent.reset_networks()
    assert torch.all(agent.actor.net.trunk.blocks[0][0].bias == 0.1)
    assert agent.actor.net.head.weight.abs().max() <= 1e-3


@pytest.mark.parametrize("fields, message", [
    ({"update_schedule": "epoch"},
     "config.update_schedule must be one of interleaved, blocks, got 'epoch'"),
    ({"update_schedule": "blocks", "update_block_steps": 0},
     "config.update_block_steps must be positive"),
    ({"update_schedule": "blocks", "update_block_steps": 1001},
     "config.update_block_steps=1001 must be a multiple of action_repeat=2"),
    ({"update_block_steps": 2000},
     "config.update_block_steps=2000 is only read with update_schedule=blocks"),
    ({"agent.init": "xavier"}, "config.agent.init must be one of default, orthogonal, rlkit"),
    ({"agent.target_init": "zeros"},
     "config.agent.target_init must be one of copy, independent, got 'zeros'"),
])
def test_invalid_settings_are_refused_in_one_line(fields, message):
    config = base_config()
    for field, value in fields.items():
        section, _, name = field.rpartition(".")
        (config[section] if section else config)[name] = value
    with pytest.raises(ConfigError) as e:
        validate(config)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_the_authors_settings_are_valid_for_every_agent():
    for name in AGENTS:
        config = base_config()
        config.agent.name = name
        config.agent.init, config.agent.target_init = "rlkit", "independent"
        config.update_schedule, config.update_block_steps = "blocks", 2000
        validate(config)
