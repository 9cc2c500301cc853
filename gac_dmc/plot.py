"""Learning curves as PNG: `python -m gac_dmc.plot <workdirs, roots or results CSVs> [--output=...]`.

One row of panels per task: evaluation return (deterministic policy, from eval/scores.jsonl or a
results CSV) and, for run folders, exploration return (training episodes, metrics/train.jsonl)
against env steps; one line per agent (and variant), the mean across seeds with a 95% bootstrap
interval when several runs share it; published anchors (--anchors) as points at their step counts.
"""

from __future__ import annotations

import os
import sys

import numpy as np
from absl import flags, logging

from gac_dmc.cli import run_app
from gac_dmc.curves import Anchors, Groups, find_runs, load_groups, read_anchors
from gac_dmc.results import ResultsError
from gac_dmc.stats import bootstrap_ci
from gac_dmc.workdir import RunPaths, save_figure_atomic

_OUTPUT = flags.DEFINE_string(
    "output", None, "PNG to write; default <the one folder given>/plots/learning_curves.png.")
_VARIANTS = flags.DEFINE_multi_string(
    "variant", [], "Only these variants of a results CSV's rows (repeat the flag; ' + ' joins "
    "several into one group); default all.")
_TASKS = flags.DEFINE_list("tasks", [], "Only these tasks' panels; default every task.")
_CURVES = flags.DEFINE_multi_string(
    "curve", [], "Only these curves of a results CSV, as agent:variant, e.g. 'sac:base' (repeat "
    "the flag); a variant may join several with ' + ', as one curve; default all.")
_ANCHORS = flags.DEFINE_string(
    "anchors", None, "Published returns to mark, e.g. ../shared/anchors/dmc_returns.csv.")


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


def plot(groups: Groups, output: str, anchors: Anchors | None = None) -> None:
    """Draws every task's panels into one PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted(groups)
    kinds = [("eval", "evaluation return")]
    if any("explore" in c for labels in groups.values() for curves in labels.values() for c in curves):
        kinds.append(("explore", "exploration return"))
    fig, axes = plt.subplots(len(tasks), len(kinds), figsize=(8 * len(kinds), 3.6 * len(tasks)),
                             squeeze=False)
    for row, task in enumerate(tasks):
        for col, (kind, title) in enumerate(kinds):
            ax = axes[row, col]
            for label in sorted(groups[task]):
                curves = [c[kind] for c in groups[task][label] if kind in c]
                steps, mean, low, high = aggregate(curves)
                if len(steps) == 0:
                    continue
                line, = ax.plot(steps, mean, label=f"{label} (n={len(curves)})")
                if len(curves) > 1:
                    ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2)
            if kind == "eval" and anchors and ax.lines:
                last = max(max(line.get_xdata()) for line in ax.lines)
                published = sorted(anchors.get(task, {}).items())
                for i, (agent, points) in enumerate(published):
                    points = [p for p in points if p[0] <= 1.05 * last]
                    if points:
                        x, y, err, _ = zip(*points)
                        shift = (i - (len(published) - 1) / 2) * 0.015 * last  # side by side
                        ax.errorbar(np.array(x) + shift, y, yerr=err, fmt="osD^vP*X"[i % 8],
                                    color="0.3",
                                    markersize=5, capsize=3, linestyle="none",
                                    label=f"{agent} (published)")
            ax.set_title(f"{task}: {title}")
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k" if x else "0")
            ax.set_ylabel("return")
            ax.grid(alpha=0.3)
            if ax.lines or ax.containers:
                ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, output)
    plt.close(fig)


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    paths = argv[1:]
    if not paths:
        sys.exit("gac_dmc.plot: error: give run folders, roots that hold runs, or results CSVs")
    missing = [p for p in paths if not (os.path.isdir(p) or p.endswith(".csv") and
                                        os.path.isfile(p))]
    if missing:
        sys.exit(f"gac_dmc.plot: error: no such folder or results CSV: {', '.join(missing)}")
    folders = [p for p in paths if not p.endswith(".csv")]
    if folders and not find_runs(folders):
        sys.exit(f"gac_dmc.plot: error: no runs (folders with config.json) under "
                 f"{', '.join(folders)}")
    curves = [tuple(c.split(":", 1)) for c in _CURVES.value]
    if any(len(c) != 2 or not all(c) for c in curves):
        sys.exit(f"gac_dmc.plot: error: --curve takes agent:variant, e.g. 'sac:base'; got "
                 f"{_CURVES.value}")
    try:
        groups = load_groups(paths, _VARIANTS.value, curves)
        anchors = read_anchors(_ANCHORS.value) if _ANCHORS.value else None
    except (ResultsError, OSError, KeyError, ValueError) as e:
        sys.exit(f"gac_dmc.plot: error: {e}")
    if _TASKS.value:
        absent = [t for t in _TASKS.value if t not in groups]
        if absent:
            sys.exit(f"gac_dmc.plot: error: no curves of {', '.join(absent)} in "
                     f"{', '.join(paths)}; it has {', '.join(sorted(groups)) or 'none'}")
        groups = {t: groups[t] for t in _TASKS.value}
    if not any(points for labels in groups.values() for curves in labels.values()
               for curve in curves for points in curve.values()):
        sys.exit(f"gac_dmc.plot: error: nothing to plot in {', '.join(paths)}: no evaluation "
                 "scores or training episodes yet (python -m gac_dmc.evaluate --workdir=<run> "
                 "scores a run)")
    if _OUTPUT.value:
        output = _OUTPUT.value
    elif len(folders) == 1 and len(paths) == 1:
        output = RunPaths(paths[0]).plot("learning_curves.png")
    else:
        sys.exit("gac_dmc.plot: error: say where to write: --output=<file.png>")
    if not output.endswith(".png"):
        sys.exit(f"gac_dmc.plot: error: --output must end in .png, got {output}")
    plot(groups, output, anchors)
    runs = sum(len(curves) for labels in groups.values() for curves in labels.values())
    print(f"wrote {output} ({runs} runs)")


if __name__ == "__main__":
    run_app(main, "gac_dmc.plot")
