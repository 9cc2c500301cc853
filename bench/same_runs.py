"""Does a switch change training where it should not? Two configs, same tasks and seeds, compared
bit for bit at their final full checkpoint (networks, optimizers, replay, env, RNGs).

  python bench/same_runs.py --b=configs/pi_e_after_reward.py --env_steps=12000

Each pair of runs trains one after the other (one thread each) into run folders under --root; a
finished run is not trained again, so a cut-off comparison is finished by the same command. State
that only one config keeps (a switch's own bookkeeping) is printed, not compared.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

from absl import flags

from gac_dmc.checkpointing import CheckpointStore, flatten_tree, tree_differences
from gac_dmc.cli import parse_seeds, run_app
from gac_dmc.config import ConfigError, require_config_file
from gac_dmc.workdir import run_folder

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_A = flags.DEFINE_string("a", os.path.join(REPO, "configs", "base.py"), "The reference config.")
_B = flags.DEFINE_string("b", None, "The config whose runs should equal the reference's.")
_EXTRA = flags.DEFINE_multi_string("override", [], "Extra --config.<field>=<value> for both.")
_TASKS = flags.DEFINE_list("tasks", ["walker-walk", "cheetah-run", "walker-run"], "Suite tasks.")
_AGENT = flags.DEFINE_string("agent", "gac", "Agent of both configs' runs.")
_SEEDS = flags.DEFINE_string("seeds", "0-2", "Seeds, as for launch/sweep.py.")
_ENV_STEPS = flags.DEFINE_integer("env_steps", 12_000, "Budget in env steps of every run.")
_ROOT = flags.DEFINE_string("root", os.path.join(REPO, "runs", "same_runs"), "Run folders.")
flags.mark_flag_as_required("b")


def train(config: str, workdir: str, task: str, seed: int) -> dict[str, Any]:
    """Trains (or finishes) one run; returns its final full checkpoint's tree."""
    proc = subprocess.run([sys.executable, "-m", "gac_dmc.train", f"--config={config}",
                           f"--workdir={workdir}", f"--config.task={task}",
                           f"--config.agent.name={_AGENT.value}", f"--config.seed={seed}",
                           f"--config.num_env_steps={_ENV_STEPS.value}",
                           "--config.num_threads=1", "--config.log_to_console=false",
                           *_EXTRA.value], cwd=REPO)
    if proc.returncode:
        raise SystemExit(f"the trainer of {workdir} exited with {proc.returncode} (its error is "
                         "above)")
    store = CheckpointStore(os.path.join(workdir, "checkpoints"), read_only=True)
    steps = store.steps()
    if not steps or steps[-1] != _ENV_STEPS.value:
        raise SystemExit(f"{workdir}: no full checkpoint at {_ENV_STEPS.value} env steps (it has "
                         f"{steps}); give a new --root for a new budget")
    return store.restore(steps[-1])[0]


def main(argv: list[str]) -> None:
    del argv
    try:
        seeds = parse_seeds(_SEEDS.value)
        require_config_file("a", _A.value)
        require_config_file("b", _B.value)
    except ConfigError as e:
        sys.exit(f"bench/same_runs.py: error: {e}")
    identical = True
    for task in _TASKS.value:
        for seed in seeds:
            trees = [train(os.path.abspath(config), run_folder(_ROOT.value, task, name, seed),
                           task, seed)
                     for name, config in (("a", _A.value), ("b", _B.value))]
            differ, only_a, only_b = tree_differences(*trees)
            identical &= not differ
            extra = [f"{path}={flatten_tree(tree)[path]}"
                     for tree, paths in zip(trees, (only_a, only_b)) for path in paths]
            print(f"{task} seed {seed} at {_ENV_STEPS.value} env steps: "
                  f"{'identical' if not differ else 'differ at ' + ', '.join(differ[:5])}"
                  f"{'; only in one: ' + ', '.join(extra) if extra else ''}", flush=True)
    sys.exit(0 if identical else 1)


if __name__ == "__main__":
    run_app(main, "bench/same_runs.py")
