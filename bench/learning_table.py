"""The learning benchmark's table: each run's final evaluation return beside published anchors."""

from __future__ import annotations

import csv
import os

import numpy as np


def final_returns(root: str, task: str, agent: str, env_steps: int) -> dict[int, float]:
    """Seed -> mean evaluation return of the policy checkpoint at `env_steps`."""
    from gac_dmc.metrics import read_rows, score_row_problem

    out = {}
    agent_dir = os.path.join(root, task, agent)
    for name in sorted(os.listdir(agent_dir)) if os.path.isdir(agent_dir) else []:
        rows = read_rows(os.path.join(agent_dir, name, "eval", "scores.jsonl"), score_row_problem)
        final = [r for r in rows if r["step"] == env_steps and r["status"] == "ok"]
        if final and name.startswith("seed"):
            out[int(name[4:])] = final[0]["return_mean"]
    return out


Anchor = tuple[float, float, int]  # published mean, standard deviation, number of seeds


def read_anchors(path: str, env_steps: int) -> dict[str, dict[str, Anchor]]:
    """task -> {source agent: (mean, std, seeds)} at exactly `env_steps`."""
    anchors: dict[str, dict[str, Anchor]] = {}
    if not os.path.exists(path):
        return anchors
    with open(path) as f:
        for row in csv.DictReader(f):
            if int(row["env_steps"]) == env_steps:
                anchors.setdefault(row["task"], {})[row["agent"]] = (
                    float(row["mean_return"]), float(row["std_return"]), int(row["n_seeds"]))
    return anchors


def welch_interval(ours: np.ndarray, anchor: Anchor, confidence: float = 0.95
                   ) -> tuple[float, float, float]:
    """Our mean minus the anchor's, and Welch's t interval of that difference (sample standard
    deviations; the anchor's published std taken as one)."""
    from scipy import stats

    mean, std, n = anchor
    var_ours, var_anchor = ours.var(ddof=1) / len(ours), std ** 2 / n
    se = np.sqrt(var_ours + var_anchor)
    dof = se ** 4 / (var_ours ** 2 / (len(ours) - 1) + var_anchor ** 2 / (n - 1))
    half = stats.t.ppf(0.5 + confidence / 2, dof) * se
    diff = ours.mean() - mean
    return float(diff), float(diff - half), float(diff + half)


def anchor_comparison(root: str, tasks: list[str], agents: list[str], env_steps: int,
                      anchors: dict[str, dict[str, Anchor]], anchor: str = "sac") -> str:
    """Markdown: each agent's mean minus the `anchor` agent's published mean, with its 95%
    Welch interval: an interval that holds 0 is a difference 3 seeds cannot resolve."""
    lines = [f"| task | {' | '.join(f'{a} - {anchor} (published)' for a in agents)} |",
             "|" + "---|" * (len(agents) + 1)]
    for task in tasks:
        cells = [task]
        for agent in agents:
            returns = np.array(list(final_returns(root, task, agent, env_steps).values()))
            if len(returns) < 2 or anchor not in anchors.get(task, {}):
                cells.append("-")
                continue
            diff, low, high = welch_interval(returns, anchors[task][anchor])
            cells.append(f"{diff:+.1f} [{low:+.1f}, {high:+.1f}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def exploration_comparison(root: str, tasks: list[str], env_steps: int, greedy: str = "gac",
                           plain: str = "sac") -> str:
    """Markdown: `greedy` minus `plain` trained with the same config, with the 95% Welch interval
    over both agents' seeds: whether GAC's exploration beats plain exploration on that critic."""
    lines = [f"| task | {greedy} - {plain} (ours, same config) |", "|---|---|"]
    for task in tasks:
        ours = np.array(list(final_returns(root, task, greedy, env_steps).values()))
        other = np.array(list(final_returns(root, task, plain, env_steps).values()))
        if len(ours) < 2 or len(other) < 2:
            lines.append(f"| {task} | - |")
            continue
        diff, low, high = welch_interval(ours, (other.mean(), other.std(ddof=1), len(other)))
        lines.append(f"| {task} | {diff:+.1f} [{low:+.1f}, {high:+.1f}] |")
    return "\n".join(lines)


def table(root: str, tasks: list[str], agents: list[str], env_steps: int,
          anchors: dict[str, dict[str, Anchor]], config_name: str = "base") -> str:
    """Markdown: ours (mean ± population std over seeds, then each seed) and the anchors, per
    task; then each agent's mean over the tasks once every task has a finished run."""
    sources = sorted({a for per_task in anchors.values() for a in per_task})
    ours = "ours" if config_name == "base" else f"ours, {config_name}"
    head = ["task", *[f"{a} ({ours})" for a in agents], *[f"{s} (published)" for s in sources]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    task_means: dict[str, list[float]] = {agent: [] for agent in agents}
    for task in tasks:
        cells = [task]
        for agent in agents:
            returns = final_returns(root, task, agent, env_steps)
            if returns:
                r = np.array(list(returns.values()))
                seeds = ", ".join(f"{v:.0f}" for _, v in sorted(returns.items()))
                cells.append(f"**{r.mean():.1f}** ± {r.std():.1f} ({len(r)}: {seeds})")
                task_means[agent].append(r.mean())
            else:
                cells.append("not finished")
        for source in sources:
            published = anchors.get(task, {}).get(source)
            cells.append(f"{published[0]:.1f} ± {published[1]:.1f} ({published[2]})"
                         if published else "-")
        lines.append("| " + " | ".join(cells) + " |")
    if len(tasks) > 1:
        cells = [f"mean over the {len(tasks)} tasks"]
        cells += [f"**{np.mean(m):.1f}**" if len(m) == len(tasks) else "-"
                  for m in task_means.values()]
        lines.append("| " + " | ".join(cells + ["-"] * len(sources)) + " |")
    return "\n".join(lines)
