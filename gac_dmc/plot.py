"""Learning curves as PNG: `python -m gac_dmc.plot <workdirs or a root> [--output=curves.png]`.

One row of panels per task: evaluation return (deterministic policy, from eval/scores.jsonl) and
exploration return (training episodes, from metrics/train.jsonl) against env steps; one line per
agent, the mean across seeds with a 95% bootstrap interval when several runs share agent and task.
"""

from __future__ import annotations

import collections
import os
import sys
from typing import Iterable

import numpy as np
from absl import app, flags, logging

from gac_dmc.cli import one_line_flags_parser
from gac_dmc.config import ConfigError, complete_saved, read_saved
from gac_dmc.metrics import RowsError, read_rows, score_row_problem, train_row_problem
from gac_dmc.stats import bootstrap_ci
from gac_dmc.workdir import RunPaths, open_new

_OUTPUT = flags.DEFINE_string(
    "output", None, "PNG to write; default <the one path given>/plots/learning_curves.png.")


def find_runs(paths: Iterable[str]) -> list[str]:
    """Run folders (those with a config.json) at or below each path, sorted."""
    runs = set()
    for path in paths:
        for root, dirs, files in os.walk(path):
            if "config.json" in files:
                runs.add(os.path.abspath(root))
                dirs.clear()  # a run holds no runs
    return sorted(runs)


def run_labels(runs: list[str]) -> dict[str, tuple[str, str]]:
    """run -> (task, label): the agent name, plus the agent fields in which runs of that agent
    differ from each other (so a GAC ablation is its own line, not averaged into GAC)."""
    configs = {run: complete_saved(read_saved(RunPaths(run).config)) for run in runs}
    by_agent = collections.defaultdict(list)
    for run, config in configs.items():
        by_agent[config["agent"]["name"]].append(config["agent"])
    labels = {}
    for run, config in configs.items():
        agent = config["agent"]
        varying = sorted(k for k in agent if k != "name" and
                         len({repr(a.get(k)) for a in by_agent[agent["name"]]}) > 1)
        suffix = ",".join(f"{k}={agent[k]}" for k in varying)
        labels[run] = (config["task"], f"{agent['name']}({suffix})" if suffix else agent["name"])
    return labels


def run_curves(run: str) -> dict[str, dict[int, float]]:
    """{"eval": {step: return}, "explore": {step: return}} of one run."""
    paths = RunPaths(run)
    return {"eval": {r["step"]: r["return_mean"]
                     for r in read_rows(paths.eval_scores, score_row_problem)
                     if r["status"] == "ok"},
            "explore": {r["step"]: r["episode_return"]
                        for r in read_rows(paths.train_metrics, train_row_problem)}}


def aggregate(curves: list[dict[int, float]]) -> tuple[np.ndarray, ...]:
    """Steps, mean and 95% interval across runs, at each step that every run has reached."""
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    mean, low, high = [], [], []
    for step in steps:
        values = np.array([c[step] for c in curves])
        lo, hi = bootstrap_ci(values)
        mean.append(values.mean())
        low.append(lo)
        high.append(hi)
    return np.array(steps), np.array(mean), np.array(low), np.array(high)


def plot(runs: list[str], output: str) -> None:
    """Draws every task's panels into one PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for run, (task, label) in run_labels(runs).items():
        groups[task][label].append(run_curves(run))
    tasks = sorted(groups)
    fig, axes = plt.subplots(len(tasks), 2, figsize=(11, 3.6 * len(tasks)), squeeze=False)
    for row, task in enumerate(tasks):
        for col, (kind, title) in enumerate((("eval", "evaluation return"),
                                             ("explore", "exploration return"))):
            ax = axes[row, col]
            for agent in sorted(groups[task]):
                runs_of_agent = [c[kind] for c in groups[task][agent]]
                steps, mean, low, high = aggregate(runs_of_agent)
                if len(steps) == 0:
                    continue
                line, = ax.plot(steps, mean, label=f"{agent} (n={len(runs_of_agent)})")
                if len(runs_of_agent) > 1:
                    ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2)
            ax.set_title(f"{task}: {title}")
            ax.set_xlabel("env steps")
            ax.set_ylabel("return")
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(output)), exist_ok=True)
    tmp = output[:-len(".png")] + ".tmp.png"
    with open_new(tmp, binary=True) as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)
    os.replace(tmp, output)


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    paths = argv[1:]
    if not paths:
        sys.exit("gac_dmc.plot: error: give one or more run folders or a root that holds runs")
    missing = [p for p in paths if not os.path.isdir(p)]
    if missing:
        sys.exit(f"gac_dmc.plot: error: no such folder: {', '.join(missing)}")
    runs = find_runs(paths)
    if not runs:
        sys.exit(f"gac_dmc.plot: error: no runs (folders with config.json) under {', '.join(paths)}")
    if _OUTPUT.value:
        output = _OUTPUT.value
    elif len(paths) == 1:
        output = os.path.join(paths[0], "plots", "learning_curves.png")
    else:
        sys.exit("gac_dmc.plot: error: with several paths, say where to write: --output=<file.png>")
    if not output.endswith(".png"):
        sys.exit(f"gac_dmc.plot: error: --output must end in .png, got {output}")
    try:
        plot(runs, output)
    except (ConfigError, RowsError) as e:
        sys.exit(f"gac_dmc.plot: error: {e}")
    print(f"wrote {output} ({len(runs)} runs)")


if __name__ == "__main__":
    app.run(main, flags_parser=one_line_flags_parser("gac_dmc.plot"))
