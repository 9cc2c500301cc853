"""Comparison report: `python -m gac_dmc.compare <root>` -> <root>/compare/comparison.{md,png}.

Per task and agent, across seeds: the final evaluation return (last scored checkpoint) and the
area under the evaluation curve (mean return over training), each as an interquartile mean with a
95% percentile-bootstrap interval over runs, computed with numpy (the statistics rliable reports).
"""

from __future__ import annotations

import collections
import os
import sys

import numpy as np
from absl import app, flags, logging

from gac_dmc.cli import one_line_flags_parser
from gac_dmc.metrics import RowsError, read_rows, score_row_problem
from gac_dmc.plot import find_runs, run_labels
from gac_dmc.stats import bootstrap_ci, interquartile_mean
from gac_dmc.workdir import RunPaths

_OUTPUT_DIR = flags.DEFINE_string("output_dir", None, "Where to write; default <root>/compare.")


def run_scores(run: str) -> tuple[float, float, int] | None:
    """(final return, area under the curve per env step, final step) of a scored run."""
    rows = sorted((r for r in read_rows(RunPaths(run).eval_scores, score_row_problem)
                   if r["status"] == "ok"),
                  key=lambda r: r["step"])
    if not rows:
        return None
    steps = np.array([r["step"] for r in rows], dtype=np.float64)
    returns = np.array([r["return_mean"] for r in rows])
    auc = returns[0] if len(rows) == 1 else np.trapezoid(returns, steps) / (steps[-1] - steps[0])
    return float(returns[-1]), float(auc), int(steps[-1])


def _cell(values: np.ndarray) -> str:
    low, high = bootstrap_ci(values, statistic=interquartile_mean)
    return f"{interquartile_mean(values):.1f} [{low:.1f}, {high:.1f}]"


def report(runs: list[str], output_dir: str) -> str:
    """Writes comparison.md and comparison.png; returns the Markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = run_labels(runs)
    groups: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for run in runs:
        scores = run_scores(run)
        if scores is not None:
            task, label = labels[run]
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
    os.makedirs(output_dir, exist_ok=True)
    tmp = os.path.join(output_dir, "comparison.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, os.path.join(output_dir, "comparison.png"))
    markdown = "\n".join(lines) + "\n"
    with open(os.path.join(output_dir, "comparison.md.tmp"), "w") as f:
        f.write(markdown)
    os.replace(os.path.join(output_dir, "comparison.md.tmp"),
               os.path.join(output_dir, "comparison.md"))
    return markdown


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    if len(argv) != 2:
        sys.exit("gac_dmc.compare: error: give one root folder that holds runs")
    root = argv[1]
    if not os.path.isdir(root):
        sys.exit(f"gac_dmc.compare: error: no such folder: {root}")
    try:
        runs = [r for r in find_runs([root]) if run_scores(r) is not None]
    except RowsError as e:
        sys.exit(f"gac_dmc.compare: error: {e}")
    if not runs:
        sys.exit(f"gac_dmc.compare: error: no evaluated runs under {root}; run gac_dmc.evaluate")
    print(report(runs, _OUTPUT_DIR.value or os.path.join(root, "compare")))


if __name__ == "__main__":
    app.run(main, flags_parser=one_line_flags_parser("gac_dmc.compare"))
