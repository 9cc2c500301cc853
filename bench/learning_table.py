"""The learning benchmark's tables, from the results CSV: final returns beside published anchors,
and differences between agents or variants with Welch intervals."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

Rows = list[dict[str, Any]]  # rows of gac_dmc.results
Cell = tuple[str, str]  # (agent, variant)


def final_returns(rows: Rows, task: str, cell: Cell, env_steps: int) -> dict[int, float]:
    """Seed -> mean evaluation return of the policy checkpoint at `env_steps`."""
    agent, variant = cell
    return {r["seed"]: r["eval_return"] for r in rows
            if (r["task"], r["agent"], r["variant"], r["env_steps"]) ==
            (task, agent, variant, env_steps)}


Anchor = tuple[float, float, int]  # published mean, standard deviation, number of seeds


def anchors_at(path: str, env_steps: int) -> dict[str, dict[str, Anchor]]:
    """task -> {source agent: (mean, std, seeds)} at exactly `env_steps`; none without the file."""
    from gac_dmc.curves import read_anchors as read_all

    if not os.path.exists(path):
        return {}
    return {task: {agent: (mean, std, n) for agent, points in agents.items()
                   for steps, mean, std, n in points if steps == env_steps}
            for task, agents in read_all(path).items()}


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


def paired_interval(ours: dict[int, float], other: dict[int, float], confidence: float = 0.95
                    ) -> tuple[float, float, float, int] | None:
    """Ours minus other seed by seed, over the seeds both hold: the mean difference, its t
    interval and the number of seeds (None under 2). The test for runs that share each seed's
    history, such as forks of the same runs, where the spread between seeds would swamp Welch's."""
    from scipy import stats

    seeds = sorted(set(ours) & set(other))
    if len(seeds) < 2:
        return None
    d = np.array([ours[s] - other[s] for s in seeds])
    half = stats.t.ppf(0.5 + confidence / 2, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return float(d.mean()), float(d.mean() - half), float(d.mean() + half), len(d)


def _interval(diff: float, low: float, high: float) -> str:
    return f"{diff:+.1f} [{low:+.1f}, {high:+.1f}]"


def anchor_comparison(rows: Rows, tasks: list[str], agents: list[str], variant: str,
                      env_steps: int, anchors: dict[str, dict[str, Anchor]],
                      anchor: str = "sac") -> str:
    """Markdown: each agent's mean minus the `anchor` agent's published mean, with its 95%
    Welch interval: an interval that holds 0 is a difference our seeds cannot resolve."""
    lines = [f"| task | {' | '.join(f'{a} - {anchor} (published)' for a in agents)} |",
             "|" + "---|" * (len(agents) + 1)]
    for task in tasks:
        cells = [task]
        for agent in agents:
            returns = np.array(list(final_returns(rows, task, (agent, variant),
                                                  env_steps).values()))
            if len(returns) < 2 or anchor not in anchors.get(task, {}):
                cells.append("-")
                continue
            cells.append(_interval(*welch_interval(returns, anchors[task][anchor])))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def differences(rows: Rows, tasks: list[str], pairs: list[tuple[Cell, Cell]],
                env_steps: int) -> str:
    """Markdown: for each pair (a, b), a's mean minus b's with the 95% Welch interval over both
    seed sets, and the paired one over the seeds both hold, per task; then both means over the
    tasks and a's relative to b's."""
    def name(cell: Cell) -> str:
        return f"{cell[0]} ({cell[1]})"

    lines = ["| task | " + " | ".join(f"{name(a)} - {name(b)}" for a, b in pairs) + " |",
             "|" + "---|" * (len(pairs) + 1)]
    means: list[list[tuple[float, float]]] = [[] for _ in pairs]
    for task in tasks:
        cells = [task]
        for i, (a, b) in enumerate(pairs):
            by_seed = final_returns(rows, task, a, env_steps)
            other_by_seed = final_returns(rows, task, b, env_steps)
            ours, other = np.array(list(by_seed.values())), np.array(list(other_by_seed.values()))
            if len(ours) < 2 or len(other) < 2:
                cells.append("-")
                continue
            means[i].append((ours.mean(), other.mean()))
            cell = _interval(*welch_interval(ours, (other.mean(), other.std(ddof=1), len(other))))
            paired = paired_interval(by_seed, other_by_seed)
            if paired:
                cell += f"; paired ({paired[3]} seeds) {_interval(*paired[:3])}"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    if len(tasks) > 1:
        cells = [f"mean over the {len(tasks)} tasks"]
        for pair_means in means:
            if len(pair_means) < len(tasks):
                cells.append("-")
                continue
            mean_a, mean_b = np.mean(pair_means, axis=0)
            cells.append(f"{mean_a:.1f} against {mean_b:.1f} "
                         f"({100 * (mean_a / mean_b - 1):+.1f}%)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table(rows: Rows, tasks: list[str], agents: list[str], variant: str, env_steps: int,
          anchors: dict[str, dict[str, Anchor]]) -> str:
    """Markdown: ours (mean ± population std over seeds, then each seed) and the anchors, per
    task; then each agent's mean over the tasks once every task has a finished run."""
    sources = sorted({a for per_task in anchors.values() for a in per_task})
    ours = "ours" if variant == "base" else f"ours, {variant}"
    head = ["task", *[f"{a} ({ours})" for a in agents], *[f"{s} (published)" for s in sources]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    task_means: dict[str, list[float]] = {agent: [] for agent in agents}
    for task in tasks:
        cells = [task]
        for agent in agents:
            returns = final_returns(rows, task, (agent, variant), env_steps)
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


def first_reward_table(rows: Rows, tasks: list[str], agents: list[str], variant: str) -> str:
    """Markdown: per task and agent, when each seed's training first saw a non-zero reward and
    how pi_E explored at that action ("-": none yet); without the rows where every seed was
    rewarded in its first episode (a dense reward), and empty where no row is left."""
    seeds = sorted({r["seed"] for r in rows})
    lines = []
    for task in tasks:
        for agent in agents:
            found = {r["seed"]: r for r in rows
                     if (r["task"], r["agent"], r["variant"]) == (task, agent, variant)}
            if not found or (len(found) == len(seeds)
                             and all(r["episode"] == 1 for r in found.values())):
                continue
            cells = [task, agent]
            for seed in seeds:
                r = found.get(seed)
                if r is None:
                    cells.append("-")
                    continue
                how = "warm-up" if r["warmup"] else (
                    f"beta_t {r['beta_t']:g}, pi_E entropy {r['pi_e_entropy']:.2f}, rank "
                    f"{r['pi_e_rank']:.0f}" if r["pi_e_entropy"] is not None else "after warm-up")
                cells.append(f"{r['env_steps']} (episode {r['episode']}, {how})")
            # A seed without a record counts as later than every seed with one.
            median = np.median([found[s]["env_steps"] if s in found else np.inf for s in seeds])
            cells.append(f"{median:.0f}" if np.isfinite(median) else "-")
            lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = ["task", "agent", *[f"seed {s}" for s in seeds], "median env steps"]
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *lines])
