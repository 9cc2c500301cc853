"""Shared helpers: tiny real training runs in subprocesses, exactly as a user starts them."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Real code paths at tiny sizes: walker-walk, 32-unit networks, a few hundred agent steps.
TINY = ("--config.agent.hidden_dims=32,32", "--config.batch_size=32",
        "--config.warmup_steps=400", "--config.num_env_steps=1200",
        "--config.eval_interval=400", "--config.checkpoint_interval=400",
        "--config.num_threads=1")


def config_file(name: str):
    """The module of configs/<name>.py, as --config=configs/<name>.py loads it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"configs.{name}",
                                                  os.path.join(REPO, "configs", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def train_command(workdir: str, *overrides: str, config: str = "configs/walker.py") -> list[str]:
    return [sys.executable, "-m", "gac_dmc.train", f"--config={os.path.join(REPO, config)}",
            f"--workdir={workdir}", *TINY, *overrides]


def evaluate_command(*flags: str) -> list[str]:
    return [sys.executable, "-m", "gac_dmc.evaluate", "--num_episodes=1", "--video_every=0",
            "--poll_seconds=0.2", *flags]


def run_evaluate(*flags: str, check: bool = True, env: dict | None = None,
                 timeout: float = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run(evaluate_command(*flags), capture_output=True, text=True, cwd=REPO,
                          timeout=timeout, env={**os.environ, **(env or {})})
    if check and proc.returncode != 0:
        raise AssertionError(f"evaluator failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def run_train(workdir: str, *overrides: str, check: bool = True,
              timeout: float = 300) -> subprocess.CompletedProcess:
    """Runs the trainer to completion and returns its exit status and output."""
    proc = subprocess.run(train_command(workdir, *overrides), capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)
    if check and proc.returncode != 0:
        raise AssertionError(f"trainer failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished tiny walker-walk GAC run (policy steps 0, 400, 800, 1200), shared read-only."""
    workdir = str(tmp_path_factory.mktemp("run") / "walker")
    run_train(workdir)
    return workdir
