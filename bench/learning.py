"""Learning benchmark: agents x tasks x seeds at a fixed env-step budget, beside published anchors.

  python bench/learning.py                  # run (or continue) the grid, then print its table
  python bench/learning.py --table_only     # the table, from bench/results/learning.csv
  python bench/learning.py --config=configs/gac_plus.py --override=--config.agent.bf16=true
  python bench/learning.py --config=configs/gac_plus.py --override=--config.reset_interval=0 \
      --fork_from=runs/bench/gac_plus --fork_step=50000   # the same runs, changed from 50k on

Runs go through launch/sweep.py (trainer + evaluator per run, resumable) into local run folders
(git-ignored, under runs/bench/ by default), so a grid cut off by a crash or a time limit is finished
by running the same command again. Every evaluation is appended to the results CSV as it appears;
that CSV is what is committed, and every table is printed from it.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys

from absl import flags

from gac_dmc import results
from gac_dmc.checkpointing import CheckpointError
from gac_dmc.cli import parse_seeds, run_app
from gac_dmc.config import ConfigError, read_saved, require_config_file
from gac_dmc.curves import require_rows
from gac_dmc.envs import published_task
from gac_dmc.fork import fork_run
from gac_dmc.metrics import RowsError
from gac_dmc.workdir import run_folder
from learning_table import (anchor_comparison, anchors_at, differences, first_reward_table,
                            table)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_CONFIG = flags.DEFINE_string("config", os.path.join(REPO, "configs", "base.py"),
                              "Config file of every run; tasks, agents and seeds come from below.")
_EXTRA = flags.DEFINE_multi_string("override", [], "Extra --config.<field>=<value> for all runs.")
_TASKS = flags.DEFINE_list("tasks", ["walker-walk", "cheetah-run", "walker-run"], "Suite tasks.")
_AGENTS = flags.DEFINE_list("agents", ["gac", "sac"], "Agents.")
_SEEDS = flags.DEFINE_string("seeds", "0-2", "Seeds, as for launch/sweep.py.")
_ENV_STEPS = flags.DEFINE_integer("env_steps", 100_000, "Budget in env steps (action repeat 2).")
_EVAL_INTERVAL = flags.DEFINE_integer(
    "eval_interval", 10_000, "Env steps between evaluations (and full checkpoints).")
_VARIANT = flags.DEFINE_string(
    "variant", None, "Name of the runs' variant in the CSV; default: the config file's name and "
    "the overrides, e.g. 'gac_plus agent.bf16=true'. With --table_only, several joined by ' + ' "
    "are read as one (seeds of one benchmark run at two precisions).")
_VERSUS = flags.DEFINE_string(
    "versus", None, "Also print each agent minus the same agent of this variant, e.g. base.")
_VERSUS_AGENT = flags.DEFINE_string(
    "versus_agent", None, "With --versus: each agent minus this agent of that variant instead, "
    "e.g. gac for a baseline's own variant against GAC.")
_ROOT = flags.DEFINE_string(
    "root", None, "Folder of the local run folders; default runs/bench/<variant>.")
_RESULTS = flags.DEFINE_string("results", os.path.join(REPO, "bench", "results", "learning.csv"),
                               "Results CSV the evaluations are appended to and tables read.")
_TRAINING = flags.DEFINE_string(
    "training_results", os.path.join(REPO, "bench", "results", "learning_training.csv"),
    "CSV of training diagnostics (alpha, Q, pi_E's entropy and rank, beta_t, ...) per evaluation.")
_FIRST_REWARD = flags.DEFINE_string(
    "first_reward_results", os.path.join(REPO, "bench", "results", "learning_first_reward.csv"),
    "CSV of each run's first non-zero training reward: env step, episode, reward, and GAC's "
    "pi_E then (beta_t, weight entropy, rank).")
_BENCHMARK = flags.DEFINE_string("benchmark", "learning", "The benchmark column of the rows.")
_COMMIT = flags.DEFINE_string(
    "commit", None, "Commit column of new rows; default: this checkout's HEAD (-dirty when its code "
    "is modified). Give it when the runs were trained by another checkout.")
_MAX_PARALLEL = flags.DEFINE_integer("max_parallel", 2, "Runs at once (one core each).")
_ALLOW_CONFIG_CHANGE = flags.DEFINE_bool(
    "allow_config_change", False, "Resume runs whose config.json differs from the grid's, such as "
    "forks of other runs trained on with a changed field; passed to the sweep.")
_FORK_FROM = flags.DEFINE_string(
    "fork_from", None, "Root of another grid: each run not yet in --root starts as the fork "
    "(gac_dmc.fork) of that grid's run of the same task, agent and seed at --fork_step, and trains "
    "on under this grid's config (implies --allow_config_change).")
_FORK_STEP = flags.DEFINE_integer("fork_step", None, "With --fork_from: the full checkpoint to "
                                  "fork at (the source runs must still keep it).")
_TABLE_ONLY = flags.DEFINE_bool(
    "table_only", False, "Run nothing: record what local runs have scored, print the table.")
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "Print every run's commands (the sweep's dry run).")
_ANCHORS = flags.DEFINE_string(
    "anchors", os.path.join(REPO, "..", "shared", "anchors", "dmc_returns.csv"),
    "Published returns (source, agent, task, env_steps, mean_return, std_return, n_seeds, ...).")
_POLL_SECONDS = 60.0


@functools.cache  # the flags are fixed once parsed; the config file is read once
def overrides() -> tuple[str, ...]:
    """--override's values, with the precision made explicit where the config leaves it to the
    hardware (agent.bf16 None): bf16 where this machine runs it natively, else fp32."""
    from gac_dmc.device import native_bf16, resolve_device

    if any(o.startswith("--config.agent.bf16=") for o in _EXTRA.value):
        return tuple(_EXTRA.value)
    module = require_config_file("config", _CONFIG.value)
    arg = _CONFIG.value.partition(":")[2]
    config = module.get_config(arg) if arg else module.get_config()
    if config.agent.bf16 is not None:
        return tuple(_EXTRA.value)
    bf16 = native_bf16(resolve_device(config.device))
    return (*_EXTRA.value, f"--config.agent.bf16={str(bf16).lower()}")


def variant(bf16: bool | None = None) -> str:
    """The runs' name in the CSV: the config file and the overrides, with agent.bf16=true exactly
    when the runs train in bf16 (`bf16`, default: what overrides() resolves to here) and nothing
    when in fp32, as every variant did before precision followed the hardware."""
    if _VARIANT.value:
        return results.variant_label(_VARIANT.value)
    named = [o for o in overrides() if not o.startswith("--config.agent.bf16=")]
    if bf16 is None:
        bf16 = any(o.lower() == "--config.agent.bf16=true" for o in overrides())
    return results.variant_name(_CONFIG.value,
                                named + (["--config.agent.bf16=true"] if bf16 else []))


def root() -> str:
    return os.path.abspath(_ROOT.value or os.path.join(REPO, "runs", "bench",
                                                       variant().replace(" ", "__")))


def sweep_command() -> list[str]:
    """The grid as a launch/sweep.py invocation: 10 evaluation episodes every eval_interval."""
    steps, interval = _ENV_STEPS.value, min(_EVAL_INTERVAL.value, _ENV_STEPS.value)
    return [sys.executable, os.path.join(REPO, "launch", "sweep.py"),
            f"--config={os.path.abspath(_CONFIG.value)}",
            f"--tasks={','.join(_TASKS.value)}", f"--agents={','.join(_AGENTS.value)}",
            f"--seeds={_SEEDS.value}", f"--root={root()}", "--executor=local",
            f"--max_parallel={_MAX_PARALLEL.value}", "--threads_per_run=1",
            "--eval_flags=--num_episodes=10 --video_every=0",
            f"--config.num_env_steps={steps}", f"--config.eval_interval={interval}",
            f"--config.checkpoint_interval={interval}", *overrides(),
            *(["--allow_config_change"] if _ALLOW_CONFIG_CHANGE.value or _FORK_FROM.value
              else [])]


def forks() -> list[tuple[str, str]]:
    """(source run, new run folder) of every run of the grid that --fork_from is to start."""
    if (_FORK_FROM.value is None) != (_FORK_STEP.value is None):
        raise ConfigError("--fork_from and --fork_step go together: the grid to fork and the step")
    if _FORK_FROM.value is None:
        return []
    pairs = []
    for task in _TASKS.value:
        for agent in _AGENTS.value:
            for seed in parse_seeds(_SEEDS.value):
                workdir = run_folder(root(), task, agent, seed)
                if not os.path.exists(os.path.join(workdir, "config.json")):
                    pairs.append((run_folder(os.path.abspath(_FORK_FROM.value), task, agent, seed),
                                  workdir))
    return pairs


def commit() -> str:
    """HEAD of this checkout, with -dirty when its code differs from HEAD ('unknown' off git)."""
    if _COMMIT.value:
        return _COMMIT.value
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", REPO, *args], capture_output=True, text=True,
                              check=True).stdout.strip()
    try:
        head = git("rev-parse", "--short=12", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", "gac_dmc", "configs",
                    "launch", "bench/*.py")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def record(head: str) -> int:
    """Appends the evaluations of the grid's local run folders, their training diagnostics and
    first rewards, not yet in the results CSVs; returns how many evaluations were new."""
    runs = []  # (workdir, variant name) of the runs that have started
    for task in _TASKS.value:
        for agent in _AGENTS.value:
            for seed in parse_seeds(_SEEDS.value):
                workdir = run_folder(root(), task, agent, seed)
                if os.path.exists(os.path.join(workdir, "config.json")):
                    used = bool(read_saved(os.path.join(workdir, "config.json"))
                                .get("agent", {}).get("bf16"))
                    runs.append((workdir, variant(bf16=used)))  # what the run trained with
    bench = _BENCHMARK.value
    # The evaluations first: a damaged diagnostic file must not hold them back.
    added = results.append(_RESULTS.value, [row for w, name in runs
                                            for row in results.run_rows(w, bench, name, head)])
    results.append(_TRAINING.value, [row for w, name in runs
                                     for row in results.train_rows(w, bench, name, head)],
                   results.TRAIN_COLUMNS)
    results.append(_FIRST_REWARD.value,
                   [row for w, name in runs
                    for row in results.first_reward_rows(w, bench, name, head)],
                   results.FIRST_REWARD_COLUMNS, results.RUN_KEY)
    return added


def run_grid() -> None:
    """Runs the sweep, appending evaluations to the CSV while it goes and once it has ended.
    SIGTERM or SIGINT is passed to the sweep, which stops its runs; what they scored is kept."""
    head = commit()
    sweep = subprocess.Popen(sweep_command(), cwd=REPO)
    stop: list[int] = []

    def pass_on(signum: int, frame: object) -> None:
        stop.append(signum)
        sweep.send_signal(signum)

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, pass_on)
    while True:
        try:
            code = sweep.wait(timeout=_POLL_SECONDS)
            break
        except subprocess.TimeoutExpired:
            try:
                record(head)
            except (results.ResultsError, ConfigError, RowsError) as e:  # the runs go on
                print(f"bench/learning.py: cannot record yet: {e}", file=sys.stderr, flush=True)
    added = record(head)
    print(f"recorded {added} new evaluations in {_RESULTS.value}", flush=True)
    if stop:
        print(f"bench/learning.py: stopped by {signal.Signals(stop[0]).name}; rerun the same "
              "command to resume", file=sys.stderr)
        sys.exit(128 + stop[0])
    if code:
        print(f"sweep exited with {code}; the table shows what has finished", file=sys.stderr)


def require_table_rows(rows: list[dict], variants: list[str]) -> None:
    """A table of a mistyped variant, task or agent would print only dashes: each is named, with
    what the results hold."""
    from gac_dmc.agents import unknown_agent

    if problem := unknown_agent(_AGENTS.value):
        raise ConfigError(problem)
    require_rows({_RESULTS.value: rows}, variants, [])
    names = {name for spec in variants for name in results.variant_names(spec)}
    held = sorted({r["task"] for r in rows if r["variant"] in names})
    for task in map(published_task, _TASKS.value):
        if task not in held:
            raise results.ResultsError(f"no rows of task {task!r} in {_RESULTS.value} for "
                                       f"{' and '.join(sorted(names))}; tasks there: "
                                       f"{', '.join(held)}")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        sys.exit(f"bench/learning.py: error: unexpected arguments {argv[1:]}")
    if _VERSUS_AGENT.value and not _VERSUS.value:
        sys.exit("bench/learning.py: error: --versus_agent needs --versus=<variant>")
    versus = results.variant_label(_VERSUS.value) if _VERSUS.value else None
    steps, agents = _ENV_STEPS.value, _AGENTS.value
    try:
        given = _ANCHORS.value and flags.FLAGS["anchors"].present
        if given and not os.path.isfile(_ANCHORS.value):
            raise results.ResultsError(f"--anchors={_ANCHORS.value}: no such file")
        anchors = anchors_at(_ANCHORS.value, steps)  # a bad file stops it before any training
        joined = len(results.variant_names(variant())) > 1
        if joined and (_DRY_RUN.value or not _TABLE_ONLY.value):
            sys.exit(f"bench/learning.py: error: --variant={variant()!r} joins variants with "
                     "' + ', which only --table_only reads (no grid, no --dry_run); name one "
                     "variant to run")
        if _DRY_RUN.value and _TABLE_ONLY.value:
            raise ConfigError("--dry_run runs nothing and --table_only only reads: pass one")
        if _ENV_STEPS.value <= 0:
            raise ConfigError(f"--env_steps must be positive, got {_ENV_STEPS.value}")
        to_fork = [] if _TABLE_ONLY.value else forks()
        if _DRY_RUN.value:
            for source, workdir in to_fork:
                print(f"fork {source} at env step {_FORK_STEP.value} into {workdir}")
            sys.exit(subprocess.call([*sweep_command(), "--dry_run"], cwd=REPO))
        if _TABLE_ONLY.value:
            if os.path.isdir(root()) and not joined:
                record(commit())
        else:
            for source, workdir in to_fork:  # each whole or not at all: a rerun forks the rest
                fork_run(source, _FORK_STEP.value, workdir)
            run_grid()
        every_row = results.read(_RESULTS.value)
        rows = results.select(every_row, benchmark=_BENCHMARK.value,
                              seed=parse_seeds(_SEEDS.value))
        first_rewards = results.select(
            results.read(_FIRST_REWARD.value, results.FIRST_REWARD_COLUMNS, results.RUN_KEY),
            benchmark=_BENCHMARK.value, seed=parse_seeds(_SEEDS.value))
        if _TABLE_ONLY.value:
            require_table_rows(every_row, [v for v in (variant(), versus) if v])
        for spec in {variant(), versus} - {None}:
            if len(results.variant_names(spec)) > 1:  # its rows again, under the joined name
                sources = results.variant_sources(rows, spec)  # the same runs in both tables
                rows += results.join_variants(rows, spec, sources)
                first_rewards += results.join_variants(first_rewards, spec, sources)
    except (results.ResultsError, ConfigError, RowsError, ValueError, CheckpointError) as e:
        sys.exit(f"bench/learning.py: error: {e}")
    tasks = [published_task(t) for t in _TASKS.value]  # as the rows and anchors spell them
    print(f"Final evaluation return at {steps} env steps ({_RESULTS.value}, variant "
          f"{variant()!r}; ours: mean ± population std over seeds (n: each seed); published: "
          "mean ± std (seeds)):\n")
    print(table(rows, tasks, agents, variant(), steps, anchors))
    print("\nOurs minus the published SAC, with 95% Welch intervals (sample std over our seeds):\n")
    print(anchor_comparison(rows, tasks, agents, variant(), steps, anchors))
    if {"gac", "sac"} <= set(agents):
        print("\nGreedy minus plain exploration on the same config, with 95% Welch intervals:\n")
        print(differences(rows, tasks, [(("gac", variant()), ("sac", variant()))], steps))
    baselines = [a for a in agents if a not in ("gac", "sac")]
    if "gac" in agents and baselines:
        print("\nEach baseline minus GAC on the same config, with 95% Welch intervals:\n")
        print(differences(rows, tasks, [((a, variant()), ("gac", variant())) for a in baselines],
                          steps))
    first = first_reward_table(first_rewards, tasks, agents, variant())
    if first:
        print("\nFirst non-zero training reward (env steps, and pi_E at that action; warm-up acts "
              "without pi_E):\n")
        print(first)
    if versus:
        other = f"{_VERSUS_AGENT.value} of" if _VERSUS_AGENT.value else "itself in"
        print(f"\nEach agent minus {other} variant {versus!r}, with 95% Welch intervals "
              "and, over the seeds both hold, paired t intervals (the test for forks of the same "
              "runs):\n")
        pairs = [((a, variant()), (_VERSUS_AGENT.value or a, versus)) for a in agents]
        print(differences(rows, tasks, [(x, y) for x, y in pairs if x != y], steps))


if __name__ == "__main__":
    run_app(main, "bench/learning.py")
