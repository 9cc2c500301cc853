import math

import numpy as np
import pytest
import torch

from conftest import ACT, OBS, batch, tiny
from gac_dmc.agents import GAC, SAC, make_agent
from gac_dmc.agents.gac import beta_t, greedy_exploration
from gac_dmc.config import base_config
from gac_dmc.networks import Critic

@pytest.mark.parametrize("cls", [SAC, GAC])
def test_update_changes_parameters_and_reports_finite_metrics(cls):
    agent = tiny(cls)
    before = agent.state()
    metrics = agent.update(batch(np.random.default_rng(0)))
    assert {"critic_loss", "actor_loss", "alpha", "alpha_loss", "q_mean", "entropy"} <= set(metrics)
    assert all(math.isfinite(v) for v in metrics.values())
    after = agent.state()
    for net in ("actor", "critic", "critic_target"):
        assert any(not np.array_equal(before[net][k], after[net][k]) for k in before[net])
    # alpha is stepped first and the new value is reported (Adam's first step moves lr exactly)
    assert metrics["alpha"] == pytest.approx(math.exp(float(after["log_alpha"])))
    assert abs(float(after["log_alpha"])) == pytest.approx(3e-4, rel=1e-3)


def test_critic_target_bootstraps_through_discount_one():
    agent = tiny(SAC)
    b = batch(np.random.default_rng(1))
    b["reward"][:] = 0
    with torch.no_grad():
        t = {k: torch.as_tensor(v) for k, v in b.items()}
        _, info = agent.critic_loss(t, torch.tensor(1.0))
        t["discount"][:] = 0
        _, terminal = agent.critic_loss(t, torch.tensor(1.0))
    assert terminal["target_q_mean"] == 0 and info["target_q_mean"] != 0


def test_state_round_trip_continues_identically():
    rng = np.random.default_rng(2)
    batches = [batch(rng) for _ in range(3)]
    a = tiny(GAC)
    a.update(batches[0])
    b = tiny(GAC)
    b.load_state(a.state())
    obs = batches[0]["obs"][0]
    assert [a.update(x) for x in batches[1:]] == [b.update(x) for x in batches[1:]]
    np.testing.assert_array_equal(a.act(obs, "explore", 5)[0], b.act(obs, "explore", 5)[0])


@pytest.mark.parametrize("cls", [SAC, GAC])
def test_eval_acts_with_tanh_of_the_mean(cls):
    agent = tiny(cls)
    obs = np.ones(OBS, np.float32)
    mu, _ = agent.actor(torch.as_tensor(obs)[None])
    action, _ = agent.act(obs, "eval")
    np.testing.assert_allclose(action, torch.tanh(mu)[0].detach().numpy())
    assert np.array_equal(action, agent.act(obs, "eval")[0])


def test_beta_t_schedule_counts_epochs_after_warmup():
    assert [beta_t(1.0, s, 1000) for s in (0, 999, 1000, 5500)] == [1.0, 1.0, 2.0, 6.0]
    assert beta_t(0.01, 2000, 1000) == pytest.approx(0.03)


def test_pi_e_from_reward_explores_as_sac_until_the_critics_train_on_a_reward():
    rng = np.random.default_rng(3)
    gac, sac = tiny(GAC, pi_e_from="reward"), tiny(SAC)
    obs = np.ones(OBS, np.float32)
    unpaid = batch(rng)
    unpaid["reward"][:] = 0
    for agent in (gac, sac):
        agent.update(unpaid)
    gac_action, info = gac.act(obs, "explore", 4000)
    assert info == {} and np.array_equal(gac_action, sac.act(obs, "explore", 4000)[0])
    window = {**unpaid, "reward": np.zeros((16, 3), np.float32),
              "discount": np.ones((16, 3), np.float32), "continues": np.ones((16, 3), bool),
              "next_obs": np.repeat(unpaid["next_obs"][:, None], 3, 1)}  # 3-step windows
    window["reward"][0, 2], window["continues"][0, 2] = 1.0, False  # past its episode's end
    gac.update(window)
    assert not gac.rewarded
    gac.update(batch(rng))  # rewards in [0, 1): pi_E from the next action, beta_t's epoch 0
    assert gac.act(obs, "explore", 5000)[1]["beta_t"] == 1.0
    assert gac.act(obs, "explore", 7000)[1]["beta_t"] == 3.0
    resumed = tiny(GAC, pi_e_from="reward")
    resumed.load_state(gac.state())
    assert (resumed.rewarded, resumed.pi_e_start) == (True, 5000)
    assert tiny(GAC).act(obs, "explore", 7000)[1]["beta_t"] == 8.0  # the paper's: from warm-up


def test_pi_e_from_reward_is_the_papers_gac_when_the_first_update_holds_a_reward():
    """The trainer's first update comes before its first exploring action; on a dense task that
    update's batch holds rewards, and the switch changes nothing from then on."""
    rng = np.random.default_rng(4)
    batches = [batch(rng) for _ in range(3)]
    paper, waiting = tiny(GAC), tiny(GAC, pi_e_from="reward")
    obs = batches[0]["obs"][0]
    for b in batches:
        assert paper.update(b) == waiting.update(b)
        for step in (0, 2, 1998):
            a, info = paper.act(obs, "explore", step)
            b_action, b_info = waiting.act(obs, "explore", step)
            assert np.array_equal(a, b_action) and info == b_info


def _greedy(beta, num_samples=64, sample_range=2.0, seed=0):
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (16,), num_critics=2)
    obs = torch.randn(1, OBS)
    mu, sigma = torch.full((1, ACT), 0.3), torch.full((1, ACT), 0.1)
    g = torch.Generator().manual_seed(seed)
    action, info = greedy_exploration(obs, mu, sigma, critic, beta, num_samples, sample_range, g)
    return action, info, (obs, mu, sigma, critic)


def test_greedy_candidates_lie_within_sample_range_sigmas():
    for seed in range(20):
        action, _, (_, mu, sigma, _) = _greedy(1.0, sample_range=2.0, seed=seed)
        assert action.shape == (1, ACT)
        assert torch.all(action >= torch.tanh(mu - 2.0 * sigma) - 1e-6)
        assert torch.all(action <= torch.tanh(mu + 2.0 * sigma) + 1e-6)


def test_greedy_weights_uniform_at_beta_zero_and_argmax_when_large():
    _, uniform, _ = _greedy(0.0, num_samples=64)
    assert uniform["pi_e_entropy"] == pytest.approx(math.log(64), rel=1e-5)
    ranks = [_greedy(1e7, seed=s)[1] for s in range(10)]
    assert all(r["pi_e_rank"] == 0 and r["pi_e_entropy"] < 1e-3 for r in ranks)


def test_greedy_scores_with_the_max_of_the_critics():
    """The chosen candidate at huge beta is the argmax of max(Q1, Q2), not of Q1 or the min."""
    torch.manual_seed(0)
    critic = Critic(OBS, ACT, (16,), num_critics=2)
    obs, mu, sigma = torch.randn(1, OBS), torch.zeros(1, ACT), torch.ones(1, ACT)
    g = torch.Generator().manual_seed(4)
    u = torch.rand((256, ACT), generator=torch.Generator().manual_seed(4))
    candidates = torch.tanh(mu + 3.0 * sigma * (2 * u - 1))
    q = critic(obs.expand(256, -1), candidates)
    action, _ = greedy_exploration(obs, mu, sigma, critic, 1e7, 256, 3.0, g)
    assert torch.equal(action[0], candidates[q.max(0).values.argmax()])


def test_make_agent_maps_config_fields():
    config = base_config()
    config.agent.hidden_dims = (8,)
    config.agent.num_samples = 5
    agent = make_agent(config.agent, OBS, ACT, device="cpu", seed=0)
    assert isinstance(agent, GAC) and agent.num_samples == 5
    config.agent.name = "sac"
    assert type(make_agent(config.agent, OBS, ACT, device="cpu", seed=0)) is SAC


def test_the_policy_runs_without_gac_dmc_as_workspace_md_describes():
    """WORKSPACE.md's recipe (layer names, mean first then log-std, tanh) reproduces act()."""
    config = base_config()
    agent = make_agent(config.agent, OBS, ACT, device="cpu", seed=3)
    tree = {k: v.detach().numpy() for k, v in agent.actor.state_dict().items()}
    obs = np.random.default_rng(0).normal(size=OBS).astype(np.float32)
    h = np.maximum(obs @ tree["net.0.weight"].T + tree["net.0.bias"], 0)
    h = np.maximum(h @ tree["net.2.weight"].T + tree["net.2.bias"], 0)
    out = h @ tree["net.4.weight"].T + tree["net.4.bias"]
    mu, log_std = out[:ACT], np.clip(out[ACT:], config.agent.log_std_min, config.agent.log_std_max)
    np.testing.assert_allclose(np.tanh(mu), agent.act(obs, "eval")[0], atol=1e-6)
    _, torch_log_std = agent.actor(torch.as_tensor(obs)[None])
    np.testing.assert_allclose(log_std, torch_log_std[0].detach().numpy(), atol=1e-6)


@pytest.mark.parametrize("name", ["gac", "sac", "td3", "oac", "rrs"])
def test_nonfinite_output_names_the_broken_network_and_changes_nothing(name):
    from gac_dmc.agents import agent_class

    agent = tiny(agent_class(name), normalize_obs=True)
    obs = np.random.default_rng(0).normal(size=OBS).astype(np.float32)
    before = (agent.generator.get_state(), agent.obs_norm.count)
    assert agent.nonfinite_output(obs) is None
    assert torch.equal(agent.generator.get_state(), before[0]) and agent.obs_norm.count == before[1]
    for network in ("critic", "actor"):  # the actor's is looked at first
        with torch.no_grad():
            next(getattr(agent, network).parameters()).fill_(float("inf"))
        assert agent.nonfinite_output(obs) == network
