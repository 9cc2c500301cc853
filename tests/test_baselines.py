"""Each baseline's and each GAC ablation's defining property, on tiny networks, and tiny real runs."""

import math
import os

import numpy as np
import pytest
import torch

from conftest import (ACT, OBS, assert_same, batch, run_evaluate, run_train, tiny, tiny_config,
                      train_here)
from gac_dmc.agents import AGENTS, GAC, OAC, RRS, TD3, agent_class
from gac_dmc.agents.gac import greedy_exploration
from gac_dmc.agents.oac import optimistic_mean
from gac_dmc.checkpointing import CheckpointStore, split_tree
from gac_dmc.envs import make_env
from gac_dmc.episode import run_episode
from gac_dmc.metrics import read_rows
from gac_dmc.networks import Critic
from gac_dmc.policy import EVAL_SEED_BASE, load_policy
from gac_dmc.workdir import RunPaths


def tensors(b):
    return {k: torch.as_tensor(v) for k, v in b.items()}


def replay_of(generator):
    """A copy of the generator's state, to replay the draws the agent will make."""
    copy = torch.Generator()
    copy.set_state(generator.get_state())
    return copy


def obs_vector(seed=0):
    return np.random.default_rng(seed).normal(size=OBS).astype(np.float32)


# ---- OAC ----------------------------------------------------------------------------------------
def test_oac_shifts_the_mean_by_mahalanobis_length_sqrt_2_delta_along_sigma_grad_q_ub():
    agent = tiny(OAC)
    obs = torch.randn(1, OBS, generator=torch.Generator().manual_seed(0))
    mu = torch.tensor([[0.3, -0.2, 0.1]])
    sigma = torch.tensor([[0.5, 1.0, 2.0]])
    mu_e = optimistic_mean(obs, mu, sigma, agent.critic, beta_ub=4.66, delta=23.53)
    pre = mu.clone().requires_grad_(True)
    q1, q2 = agent.critic(obs, torch.tanh(pre))
    (g,) = torch.autograd.grad((q1 + q2) / 2 + 4.66 * (q1 - q2).abs() / 2, pre)
    direction = sigma.pow(2) * g
    norm = float((g * direction).sum().sqrt())
    shift = mu_e - mu
    mahalanobis = float((shift.pow(2) / sigma.pow(2)).sum())
    # (mu_E - mu)^T Sigma^-1 (mu_E - mu) = 2 delta, up to the 1e-5 guarding the division
    assert mahalanobis == pytest.approx(2 * 23.53 * (norm / (norm + 1e-5)) ** 2, rel=1e-5)
    assert mahalanobis == pytest.approx(2 * 23.53, rel=1e-3)
    torch.testing.assert_close(shift / shift.norm(), direction / direction.norm())


def test_oac_explores_around_the_shifted_mean_and_evaluates_with_tanh_mu():
    agent = tiny(OAC)
    obs = obs_vector()
    obs_t = torch.as_tensor(obs)[None]
    mu, log_std = agent.actor(obs_t)
    mu_e = optimistic_mean(obs_t, mu, log_std.exp(), agent.critic, agent.beta_ub, agent.delta)
    noise = torch.randn(mu.shape, generator=replay_of(agent.generator))
    action, info = agent.act(obs, "explore")
    np.testing.assert_allclose(action, torch.tanh(mu_e + log_std.exp() * noise)[0].detach(),
                               rtol=1e-5, atol=1e-6)
    assert info["oac_shift"] > 0
    np.testing.assert_array_equal(agent.act(obs, "eval")[0], torch.tanh(mu)[0].detach().numpy())


# ---- TD3 ----------------------------------------------------------------------------------------
def _changed(before, after, net):
    return any(not np.array_equal(before[net][k], after[net][k]) for k in before[net])


def test_td3_updates_actor_and_targets_only_every_second_update():
    agent = tiny(TD3)
    rng = np.random.default_rng(0)
    for update in range(1, 5):
        before = agent.state()
        metrics = agent.update(batch(rng))
        after = agent.state()
        delayed = update % 2 == 0
        assert _changed(before, after, "critic")
        for net in ("actor", "actor_target", "critic_target"):
            assert _changed(before, after, net) == delayed, (update, net)
        assert ("actor_loss" in metrics) == delayed


def test_td3_explores_with_clipped_gaussian_noise_and_evaluates_deterministically():
    agent = tiny(TD3)
    obs = obs_vector()
    mean = agent.act(obs, "eval")[0]
    assert np.array_equal(mean, agent.act(obs, "eval")[0])
    noise = np.stack([agent.act(obs, "explore")[0] for _ in range(2000)]) - mean
    assert abs(noise.std() - 0.1) < 0.01 and abs(noise.mean()) < 0.01
    # Warm-up: uniform in [-1, 1], as Fujimoto et al.'s start steps; or the policy with its noise.
    warmup = np.stack([agent.act(obs, "warmup")[0] for _ in range(2000)])
    assert abs(warmup.std() - 3 ** -0.5) < 0.02 and abs(warmup.mean()) < 0.02
    agent = tiny(TD3, warmup_actions="policy")
    noise = np.stack([agent.act(obs, "warmup")[0] for _ in range(2000)]) - mean
    assert abs(noise.std() - 0.1) < 0.01 and abs(noise.mean()) < 0.01


def test_td3_target_uses_min_of_critics_and_clipped_smoothing_noise():
    agent = tiny(TD3, policy_noise=10.0, noise_clip=0.5)
    b = tensors(batch(np.random.default_rng(1)))
    with torch.no_grad():
        target = agent.td_target(b["reward"], b["discount"], torch.tensor([[1.0], [3.0]]))
    torch.testing.assert_close(target, b["reward"] + agent.gamma * b["discount"])
    next_action = agent.actor_target(b["next_obs"]).detach()
    noise = 10.0 * torch.randn(next_action.shape, generator=replay_of(agent.generator))
    smoothed = (next_action + noise.clamp(-0.5, 0.5)).clamp(-1, 1)
    expected = b["reward"] + agent.gamma * b["discount"] * (
        agent.critic_target(b["next_obs"], smoothed).min(0).values)
    _, info = agent.critic_loss(b)
    assert float(info["target_q_mean"]) == pytest.approx(float(expected.mean()), rel=1e-6)


# ---- RRS ----------------------------------------------------------------------------------------
def _equal_heads(agent):
    """Copies head 0's target critics into every head: then only the shifts tell heads apart."""
    with torch.no_grad():
        for p in agent.critic_target.parameters():
            heads = p.view(agent.num_heads, -1, *p.shape[1:])
            heads.copy_(heads[:1].clone().expand_as(heads))


def test_rrs_head_targets_differ_by_exactly_the_shift_difference():
    agent = tiny(RRS, reward_shifts=(-0.5, 0.0, 0.5))
    assert agent.critic.num_critics == 6
    _equal_heads(agent)
    b = tensors(batch(np.random.default_rng(2)))
    with torch.no_grad():
        next_q = agent.critic_target(b["next_obs"], agent.actor_target(b["next_obs"]))
        target = agent.heads(agent.td_target(b["reward"], b["discount"], next_q))
    shifts = (-0.5, 0.0, 0.5)
    for k in range(3):
        torch.testing.assert_close(target[k, 0], target[k, 1], rtol=0, atol=0)
        for j in range(3):
            torch.testing.assert_close(target[k, 0] - target[j, 0],
                                       torch.full_like(b["reward"], shifts[k] - shifts[j]),
                                       rtol=0, atol=1e-6)


def test_rrs_trains_on_shifted_rewards_and_a_shift_changes_nothing_else():
    rng = np.random.default_rng(3)
    b = batch(rng)
    up, zero = tiny(RRS, reward_shifts=(0.5,)), tiny(RRS, reward_shifts=(0.0,))
    m_up, m_zero = up.update(b), zero.update(b)
    assert m_up["target_q_mean"] - m_zero["target_q_mean"] == pytest.approx(0.5, abs=1e-5)
    assert m_up["q_mean"] == m_zero["q_mean"]


def test_rrs_actor_follows_the_selected_head_which_is_redrawn_after_enough_steps():
    agent = tiny(RRS)
    q = torch.arange(6.0)[:, None]
    heads = set()
    assert agent.drawn_at == 0
    for episode in range(1, 60):
        head = agent.head
        agent.on_episode_end(500 * episode)
        if episode % 2:  # 500 steps after the last draw: too early
            assert agent.head == head and agent.drawn_at == 500 * (episode - 1)
        else:
            assert agent.drawn_at == 500 * episode
        assert float(agent.actor_q(q)) == 2 * agent.head
        heads.add(agent.head)
    assert heads == {0, 1, 2}


def test_rrs_with_the_one_shift_0_is_td3_bit_for_bit():
    rrs, td3 = tiny(RRS, reward_shifts=(0.0,)), tiny(TD3)
    rng_rrs, rng_td3 = np.random.default_rng(5), np.random.default_rng(5)
    for step in range(1, 13):
        obs = obs_vector(step)
        np.testing.assert_array_equal(rrs.act(obs, "explore")[0], td3.act(obs, "explore")[0])
        assert rrs.update(batch(rng_rrs)) == td3.update(batch(rng_td3))
        if step % 4 == 0:
            rrs.on_episode_end(1000 * step)
    state = rrs.state()
    assert (state.pop("head"), state.pop("drawn_at")) == (0, 12000)
    assert_same(state, td3.state())


def test_rrs_evaluation_ignores_shifts_and_the_selected_head():
    obs = obs_vector()
    agent = tiny(RRS)
    action = agent.act(obs, "eval")[0]
    np.testing.assert_array_equal(action, tiny(TD3).act(obs, "eval")[0])  # same actor init
    np.testing.assert_array_equal(action, tiny(RRS, reward_shifts=(3.0, -7.0)).act(obs, "eval")[0])
    for head in range(3):
        agent.head = head
        np.testing.assert_array_equal(action, agent.act(obs, "eval")[0])


# ---- GAC ablations --------------------------------------------------------------------------------
def _learning(agent, seed=4):
    rng = np.random.default_rng(seed)
    metrics = [agent.update(batch(rng)) for _ in range(2)]
    return metrics, agent.state()


@pytest.mark.parametrize("switch", [{"q_choice": "random"}, {"q_choice": "min"},
                                    {"q_choice": "mean"}, {"greedy": False}])
def test_exploration_switches_leave_learning_and_evaluation_unchanged(switch):
    default, variant = tiny(GAC), tiny(GAC, **switch)
    obs = obs_vector()
    np.testing.assert_array_equal(default.act(obs, "eval")[0], variant.act(obs, "eval")[0])
    m_default, s_default = _learning(default)
    m_variant, s_variant = _learning(variant)
    assert m_default == m_variant
    assert_same(s_default, s_variant)


def test_target_pessimism_changes_only_the_target():
    default, mean_target, halfway = tiny(GAC), tiny(GAC, target_pessimism=0.0), tiny(
        GAC, target_pessimism=0.5)
    b = tensors(batch(np.random.default_rng(5)))
    q = default.critic_target(b["next_obs"], b["action"])
    torch.testing.assert_close(mean_target.target_q(b["next_obs"], b["action"]), q.mean(0))
    torch.testing.assert_close(halfway.target_q(b["next_obs"], b["action"]),
                               (q.mean(0) + q.min(0).values) / 2)
    assert torch.equal(default.target_q(b["next_obs"], b["action"]), q.min(0).values)
    obs = obs_vector()
    for mode in ("explore", "warmup", "eval"):
        np.testing.assert_array_equal(default.act(obs, mode, 100)[0],
                                      mean_target.act(obs, mode, 100)[0])
    assert _learning(default)[0] != _learning(mean_target)[0]


def _candidates(q_choice, seed, num_samples=64):
    """pi_E at a huge beta_t, and the candidates and critic values it saw."""
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (16,), num_critics=2)
    obs, mu, sigma = torch.randn(1, OBS), torch.zeros(1, ACT), torch.ones(1, ACT)
    replay = torch.Generator().manual_seed(seed)
    u = torch.rand((num_samples, ACT), generator=replay)
    candidates = torch.tanh(mu + 3.0 * sigma * (2 * u - 1))
    action, _ = greedy_exploration(obs, mu, sigma, critic, 1e7, num_samples, 3.0,
                                   torch.Generator().manual_seed(seed), q_choice)
    with torch.no_grad():
        q = critic(obs.expand(num_samples, -1), candidates)
    return action[0], candidates, q, replay


@pytest.mark.parametrize("q_choice, reduce", [("max", lambda q: q.max(0).values),
                                              ("min", lambda q: q.min(0).values),
                                              ("mean", lambda q: q.mean(0))])
def test_q_choice_scores_candidates_with_the_named_reduction(q_choice, reduce):
    for seed in range(5):
        action, candidates, q, _ = _candidates(q_choice, seed)
        assert torch.equal(action, candidates[reduce(q).argmax()])


def test_q_choice_random_scores_with_one_critic_drawn_per_acting_step():
    drawn = []
    for seed in range(12):
        action, candidates, q, replay = _candidates("random", seed)
        critic = int(torch.randint(2, (), generator=replay))
        assert torch.equal(action, candidates[q[critic].argmax()])
        drawn.append(critic)
    assert set(drawn) == {0, 1}


def test_greedy_off_draws_candidates_uniformly():
    agent = tiny(GAC, greedy=False, num_samples=16)
    _, info = agent.act(obs_vector(), "explore", 50_000)
    assert info["beta_t"] == 0.0
    assert info["pi_e_entropy"] == pytest.approx(math.log(16), rel=1e-6)


def test_three_critics_take_the_min_over_all_in_the_target():
    agent = tiny(GAC, num_critics=3)
    b = tensors(batch(np.random.default_rng(6)))
    q = agent.critic_target(b["next_obs"], b["action"])
    assert q.shape == (3, len(b["reward"]))
    torch.testing.assert_close(agent.target_q(b["next_obs"], b["action"]), q.min(0).values)
    assert all(math.isfinite(v) for v in agent.update(batch(np.random.default_rng(6))).values())


# ---- every agent: exact resume ---------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(AGENTS))
def test_state_round_trip_continues_identically(name):
    rng = np.random.default_rng(7)
    batches = [batch(rng) for _ in range(4)]
    a = tiny(agent_class(name))
    a.update(batches[0])  # an odd update count: TD3's next update is a critic step only
    a.on_episode_end(5000)
    state = a.state()
    split_tree(state)  # numpy arrays and JSON scalars only
    b = tiny(agent_class(name))
    b.load_state(state)
    obs = batches[0]["obs"][0]
    assert [a.update(x) for x in batches[1:]] == [b.update(x) for x in batches[1:]]
    for mode in ("warmup", "explore", "eval"):
        np.testing.assert_array_equal(a.act(obs, mode, 5)[0], b.act(obs, mode, 5)[0])
    a.on_episode_end(7000)
    b.on_episode_end(7000)
    assert_same(a.state(), b.state())


# ---- Proposition 1: log-sum-exp and softmax operators ------------------------------------------
def lse(q, beta):
    """lse_beta(Q) = (1/beta) log sum_i exp(beta Q_i), the paper's definition (no 1/n)."""
    return torch.logsumexp(beta * q, 0) / beta


def sm(q, beta):
    """sm_beta(Q) = sum_i softmax(beta Q)_i Q_i."""
    return (torch.softmax(beta * q, 0) * q).sum()


def entropy(weights):
    return -(weights * weights.clamp_min(1e-300).log()).sum()


def test_proposition_1_lse_minus_sm_is_entropy_over_beta_at_most_log_n_over_beta():
    q = torch.randn(10, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    previous = -math.inf
    for beta in (0.01, 0.1, 1.0, 10.0, 100.0, 1e4):
        gap = lse(q, beta) - sm(q, beta)
        h = entropy(torch.softmax(beta * q, 0))
        assert float(gap) == pytest.approx(float(h / beta), rel=1e-9, abs=1e-12)
        assert 0 <= float(gap) <= math.log(10) / beta
        assert previous <= float(sm(q, beta)) <= float(q.max())
        previous = float(sm(q, beta))
    assert float(q.max() - sm(q, 1e4)) < 1e-6


def test_pi_e_weights_are_softmax_of_q_max_uniform_at_zero_argmax_when_large():
    num_samples = 32
    _, candidates, q, _ = _candidates("max", seed=8, num_samples=num_samples)
    q_max = q.max(0).values.double()
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (16,), num_critics=2)
    obs = torch.randn(1, OBS)
    for beta in (0.0, 0.5, 5.0, 1e7):
        action, info = greedy_exploration(obs, torch.zeros(1, ACT), torch.ones(1, ACT), critic,
                                          beta, num_samples, 3.0,
                                          torch.Generator().manual_seed(8))
        weights = torch.softmax(beta * q_max, 0)
        assert info["pi_e_entropy"] == pytest.approx(float(entropy(weights)), abs=1e-4)
        if beta:
            assert info["pi_e_entropy"] == pytest.approx(
                float(beta * (lse(q_max, beta) - sm(q_max, beta))), abs=1e-4)
    assert float(entropy(torch.softmax(0.0 * q_max, 0))) == pytest.approx(math.log(num_samples))
    assert info["pi_e_rank"] == 0 and torch.equal(action[0], candidates[q_max.argmax()])


# ---- the real trainer and evaluator --------------------------------------------------------------
def assert_trained_and_resumed(name, paths):
    """Policy checkpoints of every eval interval, and the redraw of RRS's head at the episode end
    at 1000 env steps."""
    assert CheckpointStore(paths.policy, read_only=True).steps() == [0, 400, 800, 1200]
    assert "critic_loss" in read_rows(paths.train_metrics)[0]
    if name == "rrs":
        tree, _ = CheckpointStore(paths.checkpoints, read_only=True).restore(1200)
        assert tree["agent"]["drawn_at"] == 1000


def scored_as_the_evaluator_scores(path):
    """A policy checkpoint that load_policy opens plays the evaluator's first episode through
    (run_episode refuses a non-finite action); the evaluator program itself is run on TD3 below."""
    agent, meta = load_policy(path)
    env = make_env(meta["config"]["task"], EVAL_SEED_BASE, meta["config"]["action_repeat"])
    try:
        ret, steps = run_episode(env, agent)
    finally:
        env.close()
    assert math.isfinite(ret) and steps == 1000


@pytest.mark.slow
def test_a_baseline_trains_resumes_and_is_scored_by_the_programs(tmp_path):
    """TD3 through the trainer and the evaluator; OAC and RRS run the same code in this process
    below."""
    workdir = str(tmp_path / "td3")
    run_train(workdir, "--config.agent.name=td3", "--config.num_env_steps=800")
    os.remove(RunPaths(workdir).done)
    proc = run_train(workdir, "--config.agent.name=td3", "--allow_config_change")
    assert "resumed from full checkpoint at env step 800" in proc.stdout
    paths = RunPaths(workdir)
    assert_trained_and_resumed("td3", paths)
    run_evaluate(f"--workdir={workdir}", "--once")
    rows = read_rows(paths.eval_scores)
    assert [r["step"] for r in rows] == [0, 400, 800, 1200]
    assert all(r["status"] == "ok" and math.isfinite(r["return_mean"]) for r in rows)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["oac", "rrs"])
def test_baseline_trains_resumes_and_acts(tmp_path, capsys, name):
    """As the trainer's main runs it and the evaluator acts, in this process."""
    workdir = str(tmp_path / name)
    assert train_here(workdir, tiny_config({"agent.name": name, "num_env_steps": 800})) == 0
    os.remove(RunPaths(workdir).done)
    capsys.readouterr()
    assert train_here(workdir, tiny_config({"agent.name": name}), allow_config_change=True) == 0
    assert "resumed from full checkpoint at env step 800" in capsys.readouterr().out
    paths = RunPaths(workdir)
    assert_trained_and_resumed(name, paths)
    for step in (0, 400, 800, 1200):
        scored_as_the_evaluator_scores(os.path.join(paths.policy, str(step)))
