"""Tidy benchmark results: one CSV row per evaluation, the form in which results are committed.

A row names the benchmark, the run (task, agent, variant, seed), the evaluation (env steps, mean
and std of the episode returns, episodes) and the commit of gac_dmc that produced it. Run folders
stay local; these rows are what tables, plots and comparisons read once the folders are gone.
"""

from __future__ import annotations

import csv
import fcntl
import math
import os
from typing import Any, Iterable

from gac_dmc.config import read_saved
from gac_dmc.envs import published_task
from gac_dmc.metrics import read_rows, score_row_problem, train_row_problem
from gac_dmc.workdir import RunPaths, read_json

KEY = ("benchmark", "task", "agent", "variant", "seed", "env_steps")  # one row per evaluation
COLUMNS = (*KEY, "eval_return", "eval_return_std", "num_episodes", "commit")
# Training diagnostics over the episodes since the previous evaluation (means of their rows in
# metrics/train.jsonl); empty where an agent does not log the metric (pi_E's are GAC's).
TRAIN_METRICS = ("episode_return", "alpha", "entropy", "q_mean", "target_q_mean", "critic_loss",
                 "beta_t", "pi_e_entropy", "pi_e_rank")
TRAIN_COLUMNS = (*KEY, "episodes", *TRAIN_METRICS, "commit")
# When a run first saw a non-zero reward (metrics/first_reward.json): env_steps is that step, and
# pi_E's state then is empty for other agents and in warm-up. Keyed by run, not step, so a rerun
# that saw it at another step is refused like any rerun that does not reproduce its run.
RUN_KEY = KEY[:-1]
FIRST_REWARD_METRICS = ("beta_t", "pi_e_entropy", "pi_e_rank")
FIRST_REWARD_COLUMNS = (*KEY, "episode", "reward", "warmup", *FIRST_REWARD_METRICS, "commit")


def _bool(text: str) -> bool:
    """What csv writes for a bool; anything else makes the row invalid."""
    if text not in ("True", "False"):
        raise ValueError(f"not a bool: {text!r}")
    return text == "True"


_TYPES = {"seed": int, "env_steps": int, "eval_return": float, "eval_return_std": float,
          "num_episodes": int, "episodes": int, "episode": int, "reward": float, "warmup": _bool,
          **{m: float for m in TRAIN_METRICS}}


def _parse(column: str, text: str) -> Any:
    if column in TRAIN_METRICS and text == "":
        return None
    return _TYPES.get(column, str)(text)


class ResultsError(ValueError):
    """A results file or row that cannot be used; its message is one line saying what to do."""


def variant_name(config_file: str, overrides: Iterable[str]) -> str:
    """'gac_plus agent.bf16=true agent.critic_width=256': the config file's name and the overrides
    (sorted, without --config.) that distinguish a run from that file's defaults."""
    stem = os.path.splitext(os.path.basename(config_file.partition(":")[0]))[0]
    return " ".join([stem, *sorted(o.removeprefix("--config.") for o in overrides)])


def read(path: str, columns: tuple[str, ...] = COLUMNS,
         key: tuple[str, ...] = KEY) -> list[dict[str, Any]]:
    """All rows of a results CSV (of `columns`, one per `key`), typed; a missing file has none."""
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = set(columns) - set(reader.fieldnames or ())
        if missing:
            raise ResultsError(f"{path} is not a results CSV: it lacks the columns "
                               f"{', '.join(sorted(missing))}")
        rows, seen = [], {}
        for line, raw in enumerate(reader, start=2):
            try:
                if None in raw.values() or None in raw:  # a field short or too many
                    raise ValueError
                rows.append({k: _parse(k, raw[k]) for k in columns})
            except (TypeError, ValueError):
                raise ResultsError(f"{path}:{line} is not a valid row ({raw}); fix or delete "
                                   "that line") from None
            if _key(rows[-1], key) in seen:  # e.g. left by a merge of two branches' rows
                what = "run and step" if "env_steps" in key else "run"
                raise ResultsError(f"{path}:{line} repeats the {what} of line "
                                   f"{seen[_key(rows[-1], key)]}; keep one of them")
            seen[_key(rows[-1], key)] = line
    return rows


def run_rows(workdir: str, benchmark: str, variant: str, commit: str) -> list[dict[str, Any]]:
    """The rows of one run folder: each successfully scored policy checkpoint, in step order."""
    paths = RunPaths(workdir)
    config = read_saved(paths.config)
    scores = sorted((r for r in read_rows(paths.eval_scores, score_row_problem) if r["status"] == "ok"),
                    key=lambda r: r["step"])
    return [{"benchmark": benchmark, "task": published_task(config["task"]),
             "agent": config["agent"]["name"], "variant": variant, "seed": int(config["seed"]),
             "env_steps": int(r["step"]),
             "eval_return": float(r["return_mean"]), "eval_return_std": float(r["return_std"]),
             "num_episodes": int(r["num_episodes"]), "commit": commit} for r in scores]


def train_rows(workdir: str, benchmark: str, variant: str, commit: str) -> list[dict[str, Any]]:
    """One row per scored evaluation of a run: the means of its training rows since the
    previous one (the first: from the start), while training rows reach that step."""
    paths = RunPaths(workdir)
    config = read_saved(paths.config)
    steps = sorted(r["step"] for r in read_rows(paths.eval_scores, score_row_problem)
                   if r["status"] == "ok")
    train = read_rows(paths.train_metrics, train_row_problem)
    rows, previous = [], -1
    for step in steps:
        if not train or train[-1]["step"] < step:
            break
        window = [r for r in train if previous < r["step"] <= step]
        previous = step
        if not window:
            continue
        means = {}
        for metric in TRAIN_METRICS:
            values = [r[metric] for r in window if isinstance(r.get(metric), (int, float))]
            means[metric] = sum(values) / len(values) if values else None
        rows.append({"benchmark": benchmark, "task": published_task(config["task"]),
                     "agent": config["agent"]["name"], "variant": variant,
                     "seed": int(config["seed"]), "env_steps": step, "episodes": len(window),
                     **means, "commit": commit})
    return rows


def first_reward_rows(workdir: str, benchmark: str, variant: str,
                      commit: str) -> list[dict[str, Any]]:
    """The run's first non-zero training reward as a row, or none while it has not seen one."""
    paths = RunPaths(workdir)
    if not os.path.exists(paths.first_reward):
        return []
    config = read_saved(paths.config)
    try:
        record = read_json(paths.first_reward)
        seen = {"env_steps": int(record["env_steps"]), "episode": int(record["episode"]),
                "reward": float(record["reward"]), "warmup": bool(record["warmup"]),
                **{m: None if record.get(m) is None else float(record[m])
                   for m in FIRST_REWARD_METRICS}}
    except (ValueError, TypeError, KeyError) as e:
        raise ResultsError(f"{paths.first_reward} is not a first-reward record ({e!r}); restore "
                           "it from the run, or delete it to record no row for the run") from None
    return [{"benchmark": benchmark, "task": published_task(config["task"]),
             "agent": config["agent"]["name"], "variant": variant, "seed": int(config["seed"]),
             **seen, "commit": commit}]


# A rerun of the same run on another CPU computes it to float rounding (other SIMD kernels sum in
# another order): its values are the recorded ones within this; a different run is far outside.
SAME_RUN_RTOL, SAME_RUN_ATOL = 1e-6, 1e-9


def _same_value(old: Any, new: Any) -> bool:
    if isinstance(old, float) and isinstance(new, float):
        return math.isclose(old, new, rel_tol=SAME_RUN_RTOL, abs_tol=SAME_RUN_ATOL)
    return old == new


def _key(row: dict[str, Any], key: tuple[str, ...] = KEY) -> tuple:
    return tuple(row[k] for k in key)


def append(path: str, new_rows: Iterable[dict[str, Any]], columns: tuple[str, ...] = COLUMNS,
           key: tuple[str, ...] = KEY) -> int:
    """Adds the rows not yet in `path` (one per `key`) and returns how many; the file stays sorted
    by `key` and is replaced atomically. A row already there is kept as it is, and one with other
    values than it (beyond float rounding) is refused."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".lock", "a") as lock:  # two grids may record into one file at once
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _append_locked(path, new_rows, columns, key)


def _append_locked(path: str, new_rows: Iterable[dict[str, Any]], columns: tuple[str, ...],
                   key: tuple[str, ...]) -> int:
    rows = {_key(r, key): r for r in read(path, columns, key)}
    added = 0
    for row in new_rows:
        old = rows.get(_key(row, key))
        if old is None:
            rows[_key(row, key)] = row
            added += 1
            continue
        changed = [c for c in columns
                   if c not in (*key, "commit") and not _same_value(old[c], row[c])]
        if changed:
            at = f" at {row['env_steps']} env steps" if "env_steps" in key else ""
            raise ResultsError(
                f"{path} already has {row['task']} {row['agent']} seed {row['seed']} of variant "
                f"{row['variant']!r}{at} with {changed[0]} {old[changed[0]]!r}, not "
                f"{row[changed[0]]!r}: a rerun of the same run must reproduce it; give a new run "
                "its own variant name")
    if added:
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows[k] for k in sorted(rows))  # str(float) round-trips
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    return added


def select(rows: Iterable[dict[str, Any]], **equal: Any) -> list[dict[str, Any]]:
    """The rows whose fields equal the given values (a list or tuple value: any of them)."""
    def matches(row: dict[str, Any]) -> bool:
        return all(row[k] in v if isinstance(v, (list, tuple)) else row[k] == v
                   for k, v in equal.items())
    return [r for r in rows if matches(r)]


def variant_names(spec: str) -> list[str]:
    """The variants a spec names: one, or several joined by ' + ' (read as one: join_variants)."""
    names = [name.strip() for name in spec.split(" + ")]
    return [name for i, name in enumerate(names) if name not in names[i + 1:]]


def variant_label(spec: str) -> str:
    """How rows of a spec are labelled: its names joined by ' + '."""
    return " + ".join(variant_names(spec))


def variant_sources(rows: Iterable[dict[str, Any]], spec: str) -> dict[tuple, str]:
    """(benchmark, task, agent, seed) -> the variant of `spec` whose rows a joined group takes
    for that run: the last one named that holds it (a rerun under a new name replaces a run that
    was lost), so that no seed is averaged with itself."""
    rank = {name: i for i, name in enumerate(variant_names(spec))}
    sources: dict[tuple, str] = {}
    for r in rows:
        run = _run(r)
        if r["variant"] in rank and (run not in sources or
                                     rank[r["variant"]] > rank[sources[run]]):
            sources[run] = r["variant"]
    return sources


def join_variants(rows: Iterable[dict[str, Any]], spec: str,
                  sources: dict[tuple, str] | None = None) -> list[dict[str, Any]]:
    """The rows of the variants that `spec` names, labelled with the spec, so that the seeds of
    one benchmark run under two names (bf16 on one machine, fp32 on another) are one group; each
    run from its variant in `sources` (default: variant_sources of these rows)."""
    rows = list(rows)
    sources = variant_sources(rows, spec) if sources is None else sources
    label = variant_label(spec)
    return [dict(r, variant=label) for r in rows if sources.get(_run(r)) == r["variant"]]


def _run(row: dict[str, Any]) -> tuple:
    return row["benchmark"], row["task"], row["agent"], row["seed"]


def curves(rows: Iterable[dict[str, Any]]) -> dict[tuple, dict[int, float]]:
    """(benchmark, task, agent, variant, seed) -> {env steps: evaluation return}."""
    out: dict[tuple, dict[int, float]] = {}
    for row in rows:
        out.setdefault(_key(row)[:-1], {})[row["env_steps"]] = row["eval_return"]
    return out
