"""The switches beyond the paper (residual networks, resets, n-step returns, target pessimism,
observation normalisation, weight decay) do what they say, are off by default, and survive a resume."""

import os

import numpy as np
import pytest
import torch

from conftest import (ACT, OBS, assert_same, batch, config_file, config_flags, run_evaluate,
                      run_train, tiny, tiny_config, train_here)
from gac_dmc.agents import GAC, SAC, TD3
from gac_dmc.agents.base import n_step_fold
from gac_dmc.checkpointing import CheckpointStore
from gac_dmc.config import ConfigError, base_config, simba_sac_settings, validate
from gac_dmc.metrics import read_rows
from gac_dmc.networks import Actor, Critic
from gac_dmc.replay import ReplayBuffer
from gac_dmc.running_norm import RunningNorm
from gac_dmc.workdir import RunPaths

RESIDUAL = {"critic_blocks": 2, "critic_width": 24, "actor_blocks": 1, "actor_width": 20}


def test_defaults_keep_the_papers_networks_and_targets():
    a = base_config().agent
    assert (a.critic_blocks, a.actor_blocks, a.n_step, a.normalize_obs) == (0, 0, 1, False)
    assert a.target_pessimism == 1.0 and base_config().reset_interval == 0
    agent = tiny(GAC)
    assert agent.critic.trunk is None and agent.obs_norm is None
    assert "obs_norm" not in agent.policy_state()


def test_residual_networks_have_the_shapes_and_independent_critics():
    critic = Critic(OBS, ACT, (16, 16), num_critics=3, num_blocks=2, width=24)
    obs, action = torch.randn(7, OBS), torch.rand(7, ACT)
    q = critic(obs, action)
    assert q.shape == (3, 7)
    assert len(critic.trunk.blocks) == 2 and critic.trunk.stem[0].weight.shape == (3, OBS + ACT, 24)
    layer_norms = [m for m in critic.modules() if type(m).__name__ == "EnsembleLayerNorm"]
    assert len(layer_norms) == 1 + 2 * 2 and layer_norms[0].weight.shape == (3, 1, 24)
    q[0].sum().backward()  # member 0's value touches only member 0's parameters
    for p in critic.parameters():
        assert p.grad[1:].abs().max() == 0 and p.grad[0].abs().max() > 0
    mu, log_std = Actor(OBS, ACT, (16, 16), num_blocks=1, width=20)(obs)
    assert mu.shape == log_std.shape == (7, ACT)
    agent = tiny(SAC, **RESIDUAL)
    info = agent.update(batch(np.random.default_rng(0)))
    assert np.isfinite(list(info.values())).all()


@pytest.mark.parametrize("cls", [GAC, TD3])
def test_reset_restores_fresh_parameters_and_optimizer_states(cls):
    agent = tiny(cls, **RESIDUAL)
    fresh = tiny(cls, **RESIDUAL)
    rng = np.random.default_rng(1)
    for _ in range(12):
        agent.update(batch(rng))
    assert len(agent.critic_opt.state) and len(agent.actor_opt.state)
    trained = agent.state()
    agent.reset_networks()
    assert not agent.critic_opt.state and not agent.actor_opt.state
    for name in ("actor", "critic"):
        now = getattr(agent, name).state_dict()
        for key, value in fresh.__getattribute__(name).state_dict().items():
            assert not np.array_equal(now[key].numpy(), trained[name][key])
            if "trunk" in key and key.endswith(("1.weight", "1.bias")) and "blocks" not in key:
                torch.testing.assert_close(now[key], value)  # layer norms back to scale 1, shift 0
    state = agent.state()
    assert_same(state["critic_target"], state["critic"])
    if cls is TD3:
        assert_same(state["actor_target"], state["actor"])
    else:  # the actor's output layer is re-initialised in +-1e-3, as at construction
        assert agent.actor.net.head.weight.abs().max() <= 1e-3
        assert float(agent.log_alpha.detach()) == float(trained["log_alpha"])  # the temperature stays
    agent.update(batch(rng))  # and learning goes on from the fresh state
    assert int(agent.critic_opt.state[0]["step"]) == 1


@pytest.mark.parametrize("cls", [SAC, GAC])  # TD3's first update leaves its actor alone
def test_weight_decay_is_decoupled_and_spares_the_temperature(cls):
    lr, decay = 3e-4, 0.5
    plain, decayed = tiny(cls, init_alpha=0.5), tiny(cls, init_alpha=0.5, weight_decay=decay)
    start = decayed.state()
    data = batch(np.random.default_rng(2))
    plain.update(data)
    decayed.update(data)
    for name in ("actor", "critic"):  # one step: AdamW's p (1 - lr wd) - lr adam, Adam's p - lr adam
        for key, value in getattr(decayed, name).state_dict().items():
            initial = torch.from_numpy(start[name][key])
            expected = getattr(plain, name).state_dict()[key] - lr * decay * initial
            torch.testing.assert_close(value, expected, rtol=0, atol=1e-7)
    assert float(decayed.log_alpha.detach()) == float(plain.log_alpha.detach())
    assert decayed.alpha_opt.weight_decay == 0.0 and decayed.critic_opt.weight_decay == decay


def test_n_step_fold_sums_discounted_rewards_up_to_the_episode_end():
    gamma = 0.9
    reward = torch.tensor([[1.0, 2.0, 4.0], [1.0, 2.0, 4.0], [1.0, 2.0, 4.0]])
    discount = torch.tensor([[1.0, 1.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    continues = torch.tensor([[True, True, True], [True, True, True], [True, False, False]])
    next_obs = torch.arange(9.0).view(3, 3, 1)
    r, d, nxt = n_step_fold(reward, discount, next_obs, continues, gamma)
    torch.testing.assert_close(r, torch.tensor([1 + 0.9 * 2 + 0.81 * 4, 1 + 0.9 * 2, 1.0]))
    torch.testing.assert_close(d, torch.tensor([0.81, 0.0, 1.0]))  # gamma * d: gamma^3, 0, gamma
    torch.testing.assert_close(nxt, torch.tensor([[2.0], [5.0], [6.0]]))
    # What lies past an episode's end (another episode, or never-written memory) never leaks in.
    reward[2, 1:], discount[2, 1:], next_obs[2, 1:] = float("nan"), float("nan"), float("nan")
    r2, d2, nxt2 = n_step_fold(reward, discount, next_obs, continues, gamma)
    torch.testing.assert_close((r2, d2, nxt2), (r, d, nxt))


def test_replay_n_step_windows_stop_at_episode_ends_and_at_the_newest_transition():
    replay = ReplayBuffer(8, 1, 1, seed=0)
    # Three episodes: 0 -> 1 -> 2 -> 3, then 3 -> 4 (its reset observation equals the last
    # next_obs: only the stored episode end separates them), then 10 -> 11 -> 12.
    episodes = [[(0, 1), (1, 2), (2, 3)], [(3, 4)], [(10, 11), (11, 12)]]
    for episode in episodes:
        for i, (obs, nxt) in enumerate(episode):
            replay.add(np.array([obs]), np.zeros(1), float(obs), 1.0, np.array([nxt]),
                       last=i == len(episode) - 1)
    expected = {0: [1, 1, 1], 1: [1, 1, 0], 2: [1, 0, 0], 3: [1, 0, 0], 10: [1, 1, 0],
                11: [1, 0, 0]}

    def check(buffer):
        b = buffer.sample(64, n_step=3)
        for obs, reward, cont, nxt in zip(b["obs"][:, 0], b["reward"], b["continues"],
                                          b["next_obs"]):
            assert cont.tolist() == [bool(e) for e in expected[obs]], (obs, cont)
            assert reward[0] == obs and nxt[0, 0] == obs + 1
        assert b["reward"].shape == (64, 3) and b["next_obs"].shape == (64, 3, 1)

    check(replay)
    assert set(replay.sample(8)) == {"obs", "action", "reward", "discount", "next_obs"}
    restored = ReplayBuffer(8, 1, 1, seed=0)
    restored.load_state(replay.state())
    check(restored)
    # A state saved before episode ends were stored: they are inferred from where the next
    # transition starts, which cannot see the end between 2 -> 3 and 3 -> 4.
    old = {k: v for k, v in replay.state().items() if k != "last"}
    restored.load_state(old)
    expected.update({2: [1, 1, 0], 1: [1, 1, 1]})
    check(restored)


def test_running_norm_matches_numpy_and_round_trips():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(500, 4))
    norm = RunningNorm(4)
    for row in data[:100]:
        norm.update(row)
    norm.update(data[100:])
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(norm.std, data.std(0), rtol=1e-7)
    out = norm(torch.as_tensor(data, dtype=torch.float32))
    np.testing.assert_allclose(out.mean(0).numpy(), 0, atol=1e-5)
    copy = RunningNorm(4)
    copy.load_state(norm.state())
    assert_same(copy.state(), norm.state())
    with pytest.raises(ValueError, match="shape"):
        RunningNorm(3).load_state(norm.state())


def test_normalised_agent_updates_statistics_only_while_training():
    agent = tiny(GAC, normalize_obs=True)
    obs = np.arange(OBS, dtype=np.float32)
    agent.act(obs, "warmup")
    agent.act(obs + 2, "explore", 10)
    agent.act(obs + 100, "eval")
    assert agent.obs_norm.count == 2
    np.testing.assert_allclose(agent.obs_norm.mean, obs + 1)
    assert "obs_norm" in agent.policy_state()


@pytest.mark.parametrize("field, value, message", [
    ("agent.critic_blocks", -1, "config.agent.critic_blocks must be >= 0"),
    ("agent.actor_width", 0, "config.agent.actor_width must be positive"),
    ("agent.n_step", 0, "config.agent.n_step must be positive"),
    ("agent.target_pessimism", 1.5, "config.agent.target_pessimism must be in [0, 1]"),
    ("reset_interval", -2, "config.reset_interval must be >= 0"),
    ("reset_interval", 1001, "config.reset_interval=1001 must be a multiple of action_repeat"),
    ("agent.n_step", 3, "config.agent.n_step > 1 does not work with rrs"),
    ("agent.weight_decay", -0.1, "config.agent.weight_decay must be >= 0"),
])
def test_invalid_switch_values_are_rejected(field, value, message):
    config = base_config()
    if "rrs" in message:
        config.agent.name = "rrs"
    section, _, name = field.rpartition(".")
    (config[section] if section else config)[name] = value
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        validate(config)


def test_runs_saved_with_target_min_resume_as_target_pessimism():
    from gac_dmc.config import config_differences, config_to_dict

    for target_min, pessimism in ((True, 1.0), (False, 0.0)):
        saved = config_to_dict(base_config())
        del saved["agent"]["target_pessimism"]
        saved["agent"]["target_min"] = target_min
        current = config_to_dict(base_config())
        current["agent"]["target_pessimism"] = pessimism
        assert config_differences(saved, current) == {}
        current["agent"]["target_pessimism"] = 0.5
        assert config_differences(saved, current) == {
            "agent.target_pessimism": [pessimism, 0.5]}


MODERN = {"agent.critic_blocks": 1, "agent.critic_width": 32, "agent.actor_blocks": 1,
          "agent.actor_width": 32, "agent.n_step": 3, "agent.normalize_obs": True,
          "agent.target_pessimism": 0.5, "reset_interval": 800, "agent.weight_decay": 0.01,
          "num_env_steps": 1200, "updates_per_env_step": 1,
          # and the SimBa repository's SAC settings (tests/test_simba_settings.py)
          "agent.warmup_actions": "uniform", "agent.init": "orthogonal",
          "agent.log_std_squash": "tanh", "agent.log_std_min": -10,
          "agent.update_order": "actor_first", "agent.temperature_loss": "alpha"}


@pytest.mark.slow
def test_all_switches_train_resume_exactly_and_evaluate(tmp_path):
    """kill -9 after the checkpoint at 800 (a reset step) and resume: the run ends bitwise
    identical to the uninterrupted one, normaliser statistics included. The resume runs in this
    process."""
    reference = str(tmp_path / "reference")
    run_train(reference, *config_flags(MODERN))
    workdir = str(tmp_path / "interrupted")
    paths = RunPaths(workdir)
    run_train(workdir, *config_flags(MODERN), kill_at="step:800")
    assert CheckpointStore(paths.checkpoints, read_only=True).steps() == [400, 800]
    assert train_here(workdir, tiny_config(MODERN)) == 0

    def final(run):
        return CheckpointStore(RunPaths(run).checkpoints, read_only=True).restore(1200)[0]

    expected, got = final(reference), final(workdir)
    assert_same(expected, got)
    assert got["agent"]["obs_norm"]["count"] == 1200 // 2  # one observation per agent step
    policy = CheckpointStore(RunPaths(reference).policy, read_only=True).restore(1200)[0]
    assert_same(policy["obs_norm"], expected["agent"]["obs_norm"])
    run_evaluate(f"--workdir={reference}", "--once")
    scores = read_rows(os.path.join(reference, "eval", "scores.jsonl"))
    assert [r["step"] for r in scores] == [0, 400, 800, 1200]
    assert all(r["status"] == "ok" for r in scores)


def test_gac_plus_config_is_valid_and_switches_the_critic_recipe_on():
    config = config_file("gac_plus").get_config("walker-run")
    validate(config)
    a = config.agent
    assert config.task == "walker-run" and a.name == "gac"
    assert (a.critic_blocks, a.critic_width, a.actor_blocks, a.actor_width) == (2, 512, 1, 256)
    assert a.normalize_obs and a.n_step == 1 and a.target_pessimism == 0.5
    # SimBa's 2 updates per agent step (configs/base.yaml there) at its action repeat of 2
    assert config.updates_per_env_step * config.action_repeat == 2
    assert config.reset_interval == 50_000
    base = base_config("walker-run").agent.to_dict()
    simba = simba_sac_settings(base_config("walker-run")).agent.to_dict()
    assert all(a[f] == v for f, v in simba.items() if base[f] != v)


def test_plots_pool_runs_saved_before_the_new_fields_with_todays_defaults(tmp_path):
    from gac_dmc.curves import run_labels
    from gac_dmc.config import config_to_dict
    from gac_dmc.workdir import write_json_atomic

    old = config_to_dict(base_config())
    for field in ("target_pessimism", "critic_blocks", "n_step", "normalize_obs", "weight_decay"):
        del old["agent"][field]
    old["agent"]["target_min"] = True
    no_min = {**old, "agent": {**old["agent"], "target_min": False}}
    runs = []
    for name, config in (("old", old), ("new", config_to_dict(base_config())), ("no_min", no_min)):
        os.makedirs(tmp_path / name)
        write_json_atomic(str(tmp_path / name / "config.json"), config)
        runs.append(str(tmp_path / name))
    labels = run_labels(runs)
    assert labels[runs[0]] == labels[runs[1]] == ("walker-walk", "gac(target_pessimism=1.0)")
    assert labels[runs[2]] == ("walker-walk", "gac(target_pessimism=0.0)")
