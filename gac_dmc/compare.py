"""Comparison report: `python -m gac_dmc.compare <root or results CSV>` -> comparison.{md,png}.

Per task and agent, across seeds: the final evaluation return (last scored checkpoint) and the
area under the evaluation curve (mean return over training), each as an interquartile mean with a
95% percentile-bootstrap interval over runs, computed with numpy (the statistics rliable reports).
"""

from __future__ import annotations

import collections
import os
import sys

import numpy as np
from absl import flags, logging

from gac_dmc.cli import run_app
from gac_dmc.config import ConfigError
from gac_dmc.curves import Groups, load_groups
from gac_dmc.metrics import RowsError
from gac_dmc.results import ResultsError
from gac_dmc.stats import bootstrap_ci, interquartile_mean
from gac_dmc.workdir import save_figure_atomic, write_text_atomic

_OUTPUT_DIR = flags.DEFINE_string(
    "output_dir", None, "Where to write; default <root>/compare, or <csv name>_compare/.")
_VARIANTS = flags.DEFINE_multi_string(
    "variant", [], "Only these variants of a results CSV's rows (repeat the flag; ' + ' joins "
    "several into one group); default all.")


def run_scores(curve: dict[int, float]) -> tuple[float, float, int] | None:
    """(final return, area under the curve per env step, final step) of one run's evaluations."""
    if not curve:
        return None
    steps = np.array(sorted(curve), dtype=np.float64)
    returns = np.array([curve[s] for s in sorted(curve)])
    auc = returns[0] if len(steps) == 1 else np.trapezoid(returns, steps) / (steps[-1] - steps[0])
    return float(returns[-1]), float(auc), int(steps[-1])


def _cell(values: np.ndarray) -> str:
    low, high = bootstrap_ci(values, statistic=interquartile_mean)
    return f"{interquartile_mean(values):.1f} [{low:.1f}, {high:.1f}]"


def report(curves: Groups, output_dir: str) -> str:
    """Writes comparison.md and comparison.png; returns the Markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for task, labels in curves.items():
        for label, runs in labels.items():
            for scores in filter(None, (run_scores(c["eval"]) for c in runs)):
                groups[task][label].append(scores)
    lines = ["| task | agent | runs | final step | final return IQM [95% CI] | "
             "AUC IQM [95% CI] |", "|---|---|---|---|---|---|"]
    tasks = sorted(groups)
    fig, axes = plt.subplots(1, max(1, len(tasks)), figsize=(4.5 * max(1, len(tasks)), 3.8),
                             squeeze=False)
    for ax, task in zip(axes[0], tasks):
        names = sorted(groups[task])
        for i, name in enumerate(names):
            final, auc, steps = (np.array(x) for x in zip(*groups[task][name]))
            step_text = str(steps[0]) if (steps == steps[0]).all() else \
                f"{steps.min()}-{steps.max()} (differ)"
            lines.append(f"| {task} | {name} | {len(final)} | {step_text} | {_cell(final)} | "
                         f"{_cell(auc)} |")
            for offset, (values, color) in enumerate(((final, "C0"), (auc, "C1"))):
                low, high = bootstrap_ci(values, statistic=interquartile_mean)
                mid = interquartile_mean(values)
                ax.errorbar(i + 0.15 * (2 * offset - 1), mid, yerr=[[mid - low], [high - mid]],
                            fmt="o", color=color, capsize=4,
                            label=("final", "AUC")[offset] if i == 0 else None)
                ax.plot(np.full(len(values), i + 0.15 * (2 * offset - 1)), values, ".",
                        color=color, alpha=0.4)
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        ax.set_title(task)
        ax.set_ylabel("evaluation return (IQM, 95% CI)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, os.path.join(output_dir, "comparison.png"))
    plt.close(fig)
    markdown = "\n".join(lines) + "\n"
    write_text_atomic(os.path.join(output_dir, "comparison.md"), markdown)
    return markdown


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    if len(argv) != 2:
        sys.exit("gac_dmc.compare: error: give one root folder that holds runs, or a results CSV")
    source = argv[1]
    if not (os.path.isdir(source) or source.endswith(".csv") and os.path.isfile(source)):
        sys.exit(f"gac_dmc.compare: error: no such folder or results CSV: {source}")
    try:
        groups = load_groups([source], _VARIANTS.value)
    except (ResultsError, RowsError, ConfigError) as e:
        sys.exit(f"gac_dmc.compare: error: {e}")
    if not any(run_scores(c["eval"]) for labels in groups.values() for runs in labels.values()
               for c in runs):
        sys.exit(f"gac_dmc.compare: error: no evaluated runs in {source}; run gac_dmc.evaluate")
    default = (os.path.splitext(source)[0] + "_compare" if source.endswith(".csv")
               else os.path.join(source, "compare"))
    print(report(groups, _OUTPUT_DIR.value or default))


if __name__ == "__main__":
    run_app(main, "gac_dmc.compare")
