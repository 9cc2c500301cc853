"""Learning curves from run folders or a results CSV: what plot, compare and status read.

A source is a folder holding runs (those with a config.json at or below it) or a results CSV
(gac_dmc.results). Curves come grouped by task and label, one curve per run (seed).
"""

from __future__ import annotations

import collections
import csv
import math
import os
from typing import Iterable

from gac_dmc.config import complete_saved, read_saved
from gac_dmc.envs import published_task
from gac_dmc.metrics import read_rows, score_row_problem, train_row_problem
from gac_dmc.workdir import FORK_TMP_SUFFIX, RunPaths

Curve = dict[str, dict[int, float]]  # "eval" (and for run folders "explore") -> {step: return}
Groups = dict[str, dict[str, list[Curve]]]  # task -> label -> one curve per run
# task -> agent -> (env steps, mean, std, seeds) of each published point
Anchors = dict[str, dict[str, list[tuple[int, float, float, int]]]]


def find_runs(paths: Iterable[str]) -> list[str]:
    """Run folders (those with a config.json) at or below each path, sorted."""
    runs = set()
    for path in paths:
        for root, dirs, files in os.walk(path):
            if "config.json" in files:
                runs.add(os.path.abspath(root))
                dirs.clear()  # a run holds no runs
            dirs[:] = [d for d in dirs if not d.endswith(FORK_TMP_SUFFIX)]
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


def run_curve(run: str) -> Curve:
    """The evaluation and exploration returns of one run folder."""
    paths = RunPaths(run)
    return {"eval": {r["step"]: r["return_mean"]
                     for r in read_rows(paths.eval_scores, score_row_problem)
                     if r["status"] == "ok"},
            "explore": {r["step"]: r["episode_return"]
                        for r in read_rows(paths.train_metrics, train_row_problem)}}


def run_groups(runs: list[str]) -> Groups:
    groups: Groups = collections.defaultdict(lambda: collections.defaultdict(list))
    for run, (task, label) in run_labels(runs).items():
        groups[task][label].append(run_curve(run))
    return groups


def csv_groups(rows: list[dict]) -> Groups:
    """Groups of a results CSV's rows: one curve per (benchmark, task, agent, variant, seed),
    labelled by the agent, and by its variant too when the rows hold several."""
    from gac_dmc import results

    several = len({r["variant"] for r in rows}) > 1
    groups: Groups = collections.defaultdict(lambda: collections.defaultdict(list))
    for (_, task, agent, variant, _), curve in sorted(results.curves(rows).items()):
        groups[task][f"{agent} ({variant})" if several else agent].append({"eval": curve})
    return groups


def require_rows(tables: dict[str, list[dict]], variants: list[str],
                 curves: list[tuple[str, str]]) -> None:
    """A variant or (agent, variant) curve asked for that no results CSV holds is a mistyped name:
    one line naming what the CSVs do hold, rather than a plot without it."""
    from gac_dmc import results

    if not tables:
        return
    rows = [r for table in tables.values() for r in table]
    where = ", ".join(tables)
    held = sorted({r["variant"] for r in rows})
    for variant in (name for spec in variants for name in results.variant_names(spec)):
        if variant not in held:
            raise results.ResultsError(f"no rows of variant {variant!r} in {where}; variants "
                                       f"there: {', '.join(held) or 'none'}")
    allowed = {results.variant_label(spec) for spec in variants}
    for agent, spec in curves:
        if variants and results.variant_label(spec) not in allowed:
            raise results.ResultsError(f"the curve {agent}:{spec} is of a variant that "
                                       f"--variant leaves out ({', '.join(variants)})")
        of_agent = sorted({r["variant"] for r in rows if r["agent"] == agent})
        for variant in results.variant_names(spec):
            if variant not in of_agent:
                raise results.ResultsError(f"no rows of agent {agent!r} in variant {variant!r} "
                                           f"in {where}; {agent}'s variants there: "
                                           f"{', '.join(of_agent) or 'none'}")


def load_groups(paths: list[str], variants: list[str] | None = None,
                curves: list[tuple[str, str]] | None = None) -> Groups:
    """The curves of every source; `variants` keeps only those variants of a CSV's rows, `curves`
    only those (agent, variant) pairs; a variant may join several with ' + ' into one group."""
    from gac_dmc import results

    groups: Groups = collections.defaultdict(lambda: collections.defaultdict(list))
    folders = [p for p in paths if not p.endswith(".csv")]
    sources = [run_groups(find_runs(folders))] if folders else []
    tables = {p: results.read(p) for p in paths if p.endswith(".csv")}
    require_rows(tables, variants or [], curves or [])
    if tables:  # one table, so that a joined variant takes each seed once across the CSVs
        rows = [r for table in tables.values() for r in table]
        if curves:  # among --variant's, as require_rows checked
            rows = [r for agent, spec in curves
                    for r in results.join_variants(results.select(rows, agent=agent), spec)]
        elif variants:
            rows = [r for spec in variants for r in results.join_variants(rows, spec)]
        sources.append(csv_groups(rows))
    for source in sources:
        for task, labels in source.items():
            for label, curves in labels.items():
                groups[published_task(task)][label] += curves  # either spelling: one group
    return groups


ANCHOR_COLUMNS = ("task", "agent", "env_steps", "mean_return", "std_return", "n_seeds")


def read_anchors(path: str) -> Anchors:
    """Published returns (../shared/anchors/dmc_returns.csv columns) by task (its published_task
    spelling) and agent; a file of other columns or values is a ResultsError naming it."""
    from gac_dmc.results import ResultsError

    anchors: Anchors = {}
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in ANCHOR_COLUMNS if c not in (reader.fieldnames or ())]
            if missing:
                raise ResultsError(f"{path} is not a file of published returns: it lacks the "
                                   f"columns {', '.join(missing)} (see "
                                   "../shared/anchors/dmc_returns.csv)")
            for line, row in enumerate(reader, start=2):
                by_agent = anchors.setdefault(published_task(row["task"]), {})
                by_agent.setdefault(row["agent"], []).append(_anchor_point(path, line, row))
    except (UnicodeDecodeError, csv.Error) as e:
        raise ResultsError(f"{path} is not a CSV file of published returns ({e})") from None
    return anchors


def _anchor_point(path: str, line: int, row: dict) -> tuple[int, float, float, int]:
    """(env steps, mean, std, seeds) of one row; Welch's interval needs a finite mean, a finite
    std >= 0 and at least 2 seeds."""
    from gac_dmc.results import ResultsError

    try:
        steps, mean, std, seeds = (int(row["env_steps"]), float(row["mean_return"]),
                                   float(row["std_return"]), int(row["n_seeds"]))
    except (TypeError, ValueError) as e:
        raise ResultsError(f"{path} line {line}: {e}; fix or remove the row") from None
    if not (math.isfinite(mean) and math.isfinite(std) and std >= 0 and seeds >= 2):
        raise ResultsError(f"{path} line {line}: a published mean and std must be finite, the "
                           f"std >= 0 and the seeds >= 2, got {mean}, {std} and {seeds}; fix or "
                           "remove the row")
    return steps, mean, std, seeds
