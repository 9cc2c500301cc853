"""Learning benchmark: agents x tasks x seeds at a fixed env-step budget, beside published anchors.

  python bench/learning.py                 # run (or continue) the grid, then print the table
  python bench/learning.py --table_only    # the table of what has finished
  python bench/learning.py --config=configs/gac_plus.py --root=bench/results/100k_plus   # issue 8

Runs go through launch/sweep.py (trainer + evaluator per run, resumable), so a grid cut off by a
session or a crash is finished by running the same command again.
"""

from __future__ import annotations

import os
import subprocess
import sys

from absl import app, flags

from learning_table import anchor_comparison, exploration_comparison, read_anchors, table

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_ROOT = flags.DEFINE_string(
    "root", os.path.join(REPO, "bench", "results", "100k"),
    "Sweep folder; the committed results live in bench/results/100k (small JSON files only).")
_CONFIG = flags.DEFINE_string("config", os.path.join(REPO, "configs", "base.py"),
                              "Config file of every run; tasks, agents and seeds come from below.")
_TASKS = flags.DEFINE_list("tasks", ["walker-walk", "cheetah-run", "walker-run"], "Suite tasks.")
_AGENTS = flags.DEFINE_list("agents", ["gac", "sac"], "Agents.")
_SEEDS = flags.DEFINE_string("seeds", "0-2", "Seeds, as for launch/sweep.py.")
_ENV_STEPS = flags.DEFINE_integer("env_steps", 100_000, "Budget in env steps (action repeat 2).")
_MAX_PARALLEL = flags.DEFINE_integer("max_parallel", 2, "Runs at once (one core each).")
_TABLE_ONLY = flags.DEFINE_bool("table_only", False, "Only print the table of existing runs.")
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "Print every run's commands (the sweep's dry run).")
_EXTRA = flags.DEFINE_multi_string("override", [], "Extra --config.<field>=<value> for all runs.")
_ANCHORS = flags.DEFINE_string(
    "anchors", os.path.join(REPO, "..", "shared", "anchors", "dmc_returns.csv"),
    "Published returns (source, agent, task, env_steps, mean_return, std_return, n_seeds, ...).")


def sweep_command() -> list[str]:
    """The grid as a launch/sweep.py invocation: 10 evaluation episodes every 10k env steps."""
    steps = _ENV_STEPS.value
    return [sys.executable, os.path.join(REPO, "launch", "sweep.py"),
            f"--config={os.path.abspath(_CONFIG.value)}",
            f"--tasks={','.join(_TASKS.value)}", f"--agents={','.join(_AGENTS.value)}",
            f"--seeds={_SEEDS.value}", f"--root={os.path.abspath(_ROOT.value)}", "--executor=local",
            f"--max_parallel={_MAX_PARALLEL.value}", "--threads_per_run=1",
            "--eval_flags=--num_episodes=10 --video_every=0",
            f"--config.num_env_steps={steps}", f"--config.eval_interval={min(10_000, steps)}",
            f"--config.checkpoint_interval={min(10_000, steps)}", *_EXTRA.value]


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        sys.exit(f"bench/learning.py: error: unexpected arguments {argv[1:]}")
    if _DRY_RUN.value:
        sys.exit(subprocess.call([*sweep_command(), "--dry_run"], cwd=REPO))
    if not _TABLE_ONLY.value:
        code = subprocess.call(sweep_command(), cwd=REPO)
        if code:
            print(f"sweep exited with {code}; the table shows what has finished", file=sys.stderr)
    print(f"Final evaluation return at {_ENV_STEPS.value} env steps (10 episodes per seed; "
          "ours: mean ± std over seeds (n: each seed); published: mean ± std (seeds)):\n")
    anchors = read_anchors(_ANCHORS.value, _ENV_STEPS.value)
    label = " ".join([os.path.splitext(os.path.basename(_CONFIG.value))[0],
                      *(o.removeprefix("--config.") for o in _EXTRA.value)])
    print(table(_ROOT.value, _TASKS.value, _AGENTS.value, _ENV_STEPS.value, anchors, label))
    print("\nOurs minus the published SAC, with 95% Welch intervals (sample std over our seeds):\n")
    print(anchor_comparison(_ROOT.value, _TASKS.value, _AGENTS.value, _ENV_STEPS.value, anchors))
    if {"gac", "sac"} <= set(_AGENTS.value):
        print("\nGreedy minus plain exploration on the same config, with 95% Welch intervals:\n")
        print(exploration_comparison(_ROOT.value, _TASKS.value, _ENV_STEPS.value))


if __name__ == "__main__":
    app.run(main)
