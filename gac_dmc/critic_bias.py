"""The critics against the returns that followed: `python -m gac_dmc.critic_bias --workdir=<run>`.

From a full checkpoint (the newest, or --step), takes the replay's last --episodes complete training
episodes and sets, at each of their agent steps, the online critics' Q(s, a) beside the discounted
return that followed in that episode (past the episode's end, the critics' value of its last state
under the deterministic policy, times its discount; the column of the critics' mean bootstraps
with their mean, that of their min with their min). Both are shown by position in the episode,
with the share of the episodes' reward earned there: whether Q is right, too high or too low where
the reward is, and where in an episode the reward comes at all. Where the critics learn different
things (RRS's heads, one per reward shift) each group's Q mean - G is shown too, each bootstrapped
with its own mean. Rewards only: a soft critic's
entropy bonus (alpha times the policy's entropy per step) is in Q and not in the return.
Where the agent's exploration reports numbers (GAC's pi_E: its weight entropy, the chosen
candidate's rank and beta_t; OAC: the length of its optimistic shift), their means are shown by
position too, for exploring at those states as the agent would at the checkpoint's step: is pi_E
greedy where the reward is?
Writes `<workdir>/plots/critic_bias_<step>.json` and prints the table.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from absl import flags

from gac_dmc.cli import run_app, run_reader_main
from gac_dmc.workdir import RunPaths, write_json_atomic

_PROG = "gac_dmc.critic_bias"

_WORKDIR = flags.DEFINE_string("workdir", None, "Run folder written by gac_dmc.train.")
_STEP = flags.DEFINE_integer("step", None, "Full checkpoint (env step) to read; default: newest.")
_EPISODES = flags.DEFINE_integer("episodes", 20, "Last complete training episodes to compare.")

# Agent steps into an episode where the table's rows begin.
ROW_STARTS = (0, 1, 10, 50, 200)


def discounted_returns(reward: np.ndarray, gamma: float, tail: float) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} over the rest of one episode, plus gamma^(T-t) * tail."""
    returns = np.empty(len(reward), dtype=np.float64)
    g = float(tail)
    for t in range(len(reward) - 1, -1, -1):
        g = float(reward[t]) + gamma * g
        returns[t] = g
    return returns


def by_position(q: np.ndarray, returns: np.ndarray, returns_min: np.ndarray, reward: np.ndarray,
                position: np.ndarray,
                groups: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
                explore: dict[str, np.ndarray] | None = None) -> list[dict[str, Any]]:
    """One row per ROW_STARTS range of positions: means of Q (over critics, and their min), of the
    returns (tail bootstrapped with the mean, and with the min), their differences, and the share
    of all reward earned there; with `groups` (name: its critics' rows of q, and the returns
    bootstrapped with their mean) each group's Q mean - G as well, and with `explore` (name: one
    value per transition) the mean of each."""
    rows, total = [], float(reward.sum())
    bounds = (*ROW_STARTS, np.inf)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        at = (position >= lo) & (position < hi)
        if not at.any():
            continue
        mean_q, min_q, g, g_min = q[:, at].mean(0), q[:, at].min(0), returns[at], returns_min[at]
        rows.append({
            "steps": f"{lo}" if hi == lo + 1 else (f"{lo}-{int(hi) - 1}" if hi < np.inf
                                                   else f"{lo}-"),
            "transitions": int(at.sum()),
            "reward_share": float(reward[at].sum() / total) if total else 0.0,
            "return": float(g.mean()),
            "q_mean": float(mean_q.mean()),
            "q_min": float(min_q.mean()),
            "bias_mean": float((mean_q - g).mean()),
            "bias_min": float((min_q - g_min).mean()),
        })
        if groups:
            rows[-1]["bias_by_group"] = {
                name: float((q[critics][:, at].mean(0) - g_group[at]).mean())
                for name, (critics, g_group) in groups.items()}
        if explore:
            rows[-1]["explore"] = {name: float(v[at].mean()) for name, v in explore.items()}
    return rows


def critic_bias(workdir: str, step: int | None, episodes: int) -> tuple[dict[str, Any], str]:
    """Reads one full checkpoint and compares; returns the report and the JSON's path."""
    import torch

    from gac_dmc.agents import make_agent
    from gac_dmc.policy import load_full

    full = load_full(workdir, step)
    step, tree, config = full.step, full.tree, full.config
    agent = make_agent(config.agent, full.meta["obs_dim"], full.meta["act_dim"], device="cpu",
                       seed=0)
    agent.load_policy_state(tree["agent"])
    agent.load_exploration_state(tree["agent"])
    chosen = full.episodes[-episodes:]
    data = {k: np.asarray(v) for k, v in tree["replay"]["data"].items()}

    def task_q(obs: torch.Tensor, action: torch.Tensor) -> np.ndarray:
        return agent.task_q(agent.critic(obs, action)).double().numpy()

    names = agent.critic_groups()
    group_critics = {name: np.flatnonzero(np.array(names) == name) for name in dict.fromkeys(names)}
    group_returns: dict[str, list[np.ndarray]] = {name: [] for name in group_critics}
    qs, returns, returns_min, rewards, positions, episode_returns = [], [], [], [], [], []
    explored: list[dict[str, float]] = []
    explore_step = step - config.warmup_steps  # the step argument of the agent's next action
    gamma = config.agent.gamma
    with torch.no_grad():
        for slots in chosen:
            obs = agent.normalize(torch.as_tensor(data["obs"][slots]))
            qs.append(task_q(obs, torch.as_tensor(data["action"][slots])))
            if hasattr(agent, "explore") and explore_step >= 0:  # TD3's noise reports nothing
                mu, log_std = agent.actor(obs)
                explored += [agent.explore(obs[t:t + 1], mu[t:t + 1], log_std[t:t + 1],
                                           explore_step)[1] for t in range(len(slots))]
            last_obs = data["next_obs"][slots[-1]]
            last_action = torch.as_tensor(agent.act(last_obs, "eval")[0]).unsqueeze(0)
            tail = task_q(agent.observe(last_obs, "eval"), last_action)[:, 0]
            tail *= float(data["discount"][slots[-1]])
            reward = data["reward"][slots].astype(np.float64)
            returns.append(discounted_returns(reward, gamma, float(tail.mean())))
            returns_min.append(discounted_returns(reward, gamma, float(tail.min())))
            for name, critics in group_critics.items():
                group_returns[name].append(
                    discounted_returns(reward, gamma, float(tail[critics].mean())))
            rewards.append(reward)
            positions.append(np.arange(len(slots)))
            episode_returns.append(float(reward.sum()))
    groups = ({name: (critics, np.concatenate(group_returns[name]))
               for name, critics in group_critics.items()} if len(group_critics) > 1 else None)
    explore = ({name: np.array([info[name] for info in explored]) for name in explored[0]}
               if explored and explored[0] else None)
    report = {
        "task": config.task, "agent": config.agent.name, "step": step,
        "episodes": len(chosen), "gamma": gamma,
        "episode_return_mean": float(np.mean(episode_returns)),
        "rows": by_position(np.concatenate(qs, 1), np.concatenate(returns),
                            np.concatenate(returns_min), np.concatenate(rewards),
                            np.concatenate(positions), groups, explore),
    }
    if explore:
        report["explore_step"] = explore_step
    if "log_alpha" in tree["agent"]:
        report["alpha"] = float(np.exp(np.asarray(tree["agent"]["log_alpha"])))
    path = RunPaths(os.path.abspath(workdir)).plot(f"critic_bias_{step}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_json_atomic(path, report)
    return report, path


def format_report(report: dict[str, Any]) -> str:
    """The report as a text table, one row per range of positions in the episode."""
    alpha = f", alpha {report['alpha']:.3g}" if "alpha" in report else ""
    lines = [f"{report['task']} {report['agent']} at {report['step']} env steps: last "
             f"{report['episodes']} training episodes, mean return {report['episode_return_mean']:.3g}"
             f", gamma {report['gamma']}{alpha}",
             f"{'agent steps':>12} {'reward %':>9} {'return':>10} {'Q mean':>10} {'Q min':>10} "
             f"{'Q mean - G':>11} {'Q min - G':>10}"]
    for r in report["rows"]:
        lines.append(f"{r['steps']:>12} {100 * r['reward_share']:>9.1f} {r['return']:>10.4g} "
                     f"{r['q_mean']:>10.4g} {r['q_min']:>10.4g} {r['bias_mean']:>11.4g} "
                     f"{r['bias_min']:>10.4g}")
    groups = list(report["rows"][0].get("bias_by_group", {}))
    if groups:
        lines.append("Q mean - G of each critic group:")
        lines.append(f"{'agent steps':>12} " + " ".join(f"{name:>12}" for name in groups))
        for r in report["rows"]:
            lines.append(f"{r['steps']:>12} " + " ".join(
                f"{r['bias_by_group'][name]:>12.4g}" for name in groups))
    names = list(report["rows"][0].get("explore", {}))
    if names:
        lines.append(f"exploring at these states as at the checkpoint (step {report['explore_step']}"
                     f" after warm-up):")
        lines.append(f"{'agent steps':>12} " + " ".join(f"{name:>12}" for name in names))
        for r in report["rows"]:
            lines.append(f"{r['steps']:>12} " + " ".join(
                f"{r['explore'][name]:>12.4g}" for name in names))
    return "\n".join(lines)


def _report() -> list[str]:
    if not _WORKDIR.value:
        raise ValueError("pass --workdir=<run folder>")
    if _EPISODES.value < 1:
        raise ValueError(f"--episodes must be at least 1, got {_EPISODES.value}")
    report, path = critic_bias(_WORKDIR.value, _STEP.value, _EPISODES.value)
    return [format_report(report), path]


if __name__ == "__main__":
    run_app(run_reader_main(_PROG, _report), _PROG)
