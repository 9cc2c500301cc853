"""Shared helpers: tiny agents and batches for the unit tests, and tiny real training runs in
subprocesses, exactly as a user starts them, or in the test process where a test pays for the
run rather than for the program's start (one subprocess case per program stays)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from typing import TYPE_CHECKING, Any, Iterator

import numpy as np
import pytest
from ml_collections import ConfigDict

if TYPE_CHECKING:
    from gac_dmc.train import Trainer

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Real code paths at tiny sizes: walker-walk, 32-unit networks, a few hundred agent steps with one
# update each (the default's two per agent step at action repeat 2 are covered by test_modern_critic).
TINY_FIELDS = {"agent.hidden_dims": (32, 32), "batch_size": 32, "updates_per_env_step": 0.5,
               "warmup_steps": 400, "num_env_steps": 1200, "eval_interval": 400,
               "checkpoint_interval": 400, "num_threads": 1}


def config_flags(fields: dict[str, Any]) -> tuple[str, ...]:
    """`fields` as the trainer's --config.<field>=<value> flags, for the runs that start it."""
    return tuple(f"--config.{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}"
                 for k, v in fields.items())


TINY = config_flags(TINY_FIELDS)

# Videos at the CPU-cheap render quality (no anti-aliasing, a small shadow map): half the cost.
CHEAP_VIDEO = ("--video_samples=0", "--video_shadow_size=512")

# A hang guard for subprocesses, not a deadline: a tiny run takes well under a minute even on a
# busy machine.
HANG_GUARD_S = 900

# The agents' unit tests: a 5-dimensional observation, 3 action dimensions, 16-unit networks.
OBS, ACT = 5, 3


def batch(rng: np.random.Generator, n: int = 16) -> dict[str, np.ndarray]:
    """A replay batch of random transitions, shaped as ReplayBuffer.sample returns it."""
    return {"obs": rng.normal(size=(n, OBS)).astype(np.float32),
            "action": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
            "reward": rng.uniform(0, 1, n).astype(np.float32),
            "discount": np.ones(n, np.float32),
            "next_obs": rng.normal(size=(n, OBS)).astype(np.float32)}


def tiny(cls: type, **kw: Any):
    """An agent of class `cls` small enough that its math runs in milliseconds."""
    return cls(OBS, ACT, hidden_dims=(16, 16), seed=0, **kw)


def assert_same(a: Any, b: Any) -> None:
    """Bitwise equality of two saved trees: same keys, dtypes, shapes, values and JSON types."""
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_same(x, y)
    elif isinstance(a, (np.ndarray, np.generic)):
        assert isinstance(b, np.ndarray) and b.dtype == a.dtype and b.shape == np.shape(a)
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b and type(a) is type(b)


def config_file(name: str):
    """The module of configs/<name>.py, as --config=configs/<name>.py loads it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"configs.{name}",
                                                  os.path.join(REPO, "configs", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def tiny_config(fields: dict[str, Any] | None = None) -> ConfigDict:
    """configs/walker.py with TINY's overrides and then `fields` ("agent.name": "td3"), for a
    trainer run in this process: the run, not a subprocess's imports, is what a test pays for."""
    c = config_file("walker").get_config()
    c.update_from_flattened_dict({**TINY_FIELDS, **(fields or {})})
    return c


@contextlib.contextmanager
def trainer_here(workdir: str, config: ConfigDict,
                 allow_config_change: bool = False) -> Iterator[Trainer]:
    """The Trainer that the trainer's main runs after its flags, in this process: its run folder
    (config.json) is written and locked until the block ends."""
    from gac_dmc.config import validate
    from gac_dmc.train import Trainer
    from gac_dmc.workdir import prepare_workdir

    validate(config)
    paths, lock, changed = prepare_workdir(config, workdir, allow_config_change)
    try:
        yield Trainer(config, paths, changed)
    finally:
        lock.close()


def train_here(workdir: str, config: ConfigDict, allow_config_change: bool = False) -> int:
    """The trainer's main after its flags, in this process: its exit status, or the exception
    (Diverged, IncompatibleCheckpoint) that main would turn into its one-line error."""
    with trainer_here(workdir, config, allow_config_change) as trainer:
        return trainer.run()


@pytest.fixture(autouse=True)
def keep_torch_threads():
    """A trainer in the test process sets torch's thread count for it; the next test gets it
    back (a module's own fixture does so for runs its module-scoped fixtures train)."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def train_command(workdir: str, *overrides: str, config: str = "configs/walker.py") -> list[str]:
    return [sys.executable, "-m", "gac_dmc.train", f"--config={os.path.join(REPO, config)}",
            f"--workdir={workdir}", *TINY, *overrides]


def evaluate_command(*flags: str) -> list[str]:
    return [sys.executable, "-m", "gac_dmc.evaluate", "--num_episodes=1", "--video_every=0",
            "--poll_seconds=0.2", *flags]


def run_module(module: str, *args: str, env: dict[str, str] | None = None
               ) -> subprocess.CompletedProcess:
    """`python -m <module> <args>` from the repository, to its end, with its output captured."""
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          cwd=REPO, timeout=HANG_GUARD_S, env=_environment(env, None))


def _finished(proc: subprocess.CompletedProcess, program: str, check: bool,
              kill_at: str | None) -> subprocess.CompletedProcess:
    if kill_at is not None:
        assert proc.returncode == -signal.SIGKILL, \
            f"{program} was not killed at {kill_at} ({proc.returncode}):\n{proc.stderr[-3000:]}"
    elif check and proc.returncode != 0:
        raise AssertionError(f"{program} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def _environment(env: dict[str, str] | None, kill_at: str | None) -> dict[str, str]:
    """The test's environment, with `env` and the kill point (WORKSPACE.md's test hook) added."""
    return {**os.environ, **(env or {}), **({"GAC_DMC_KILL_AT": kill_at} if kill_at else {})}


def run_evaluate(*flags: str, check: bool = True, env: dict | None = None,
                 kill_at: str | None = None,
                 timeout: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
    """Runs the evaluator to its end, or with `kill_at` until it SIGKILLs itself there."""
    proc = subprocess.run(evaluate_command(*flags), capture_output=True, text=True, cwd=REPO,
                          timeout=timeout, env=_environment(env, kill_at))
    return _finished(proc, "evaluator", check, kill_at)


def run_train(workdir: str, *overrides: str, check: bool = True, kill_at: str | None = None,
              timeout: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
    """Runs the trainer to its end, or with `kill_at` until it SIGKILLs itself there; returns its
    exit status and output."""
    proc = subprocess.run(train_command(workdir, *overrides), capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=_environment(None, kill_at))
    return _finished(proc, "trainer", check, kill_at)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished tiny walker-walk GAC run (policy steps 0, 400, 800, 1200), shared read-only."""
    workdir = str(tmp_path_factory.mktemp("run") / "walker")
    run_train(workdir)
    return workdir
