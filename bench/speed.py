"""Speed benchmark: learner updates/s, end-to-end env steps/s of the real trainer, Stable-Baselines3
SAC side by side (interleaved), and peak memory of a 1M-transition humanoid replay.

  python bench/speed.py                       # everything, humanoid-run sizes, one torch thread
  python bench/speed.py --parts=learner --threads=2
  python bench/speed.py --parts=end_to_end,sb3 --tasks=walker-walk
  python bench/speed.py --parts=learner --bf16 --agent_config=configs/gac_plus.py \
      --agent_config.agent.critic_width=256     # another config file's agent, overridden

SB3 needs the optional extra: pip install -e '.[bench]' (stable-baselines3, shimmy).
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from absl import flags, logging
import ml_collections
from ml_collections import config_flags

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PARTS = ("learner", "end_to_end", "sb3", "memory")
_PARTS = flags.DEFINE_list("parts", list(PARTS), "What to measure.")
_TASKS = flags.DEFINE_list("tasks", ["humanoid-run", "walker-walk"], "Tasks for end-to-end runs.")
_AGENTS = flags.DEFINE_list("agents", ["gac", "sac"], "Our agents to measure.")
_THREADS = flags.DEFINE_integer("threads", 1, "torch threads (ours and SB3's).")
_WIDTH = flags.DEFINE_integer("width", 256, "Hidden width of both 2-layer MLPs.")
_BATCH = flags.DEFINE_integer("batch", 256, "Batch size.")
_UPDATES = flags.DEFINE_integer("updates", 300, "Timed learner updates per repeat.")
_REPEATS = flags.DEFINE_integer("repeats", 3, "Repeats; medians are reported.")
_WARMUP = flags.DEFINE_integer("warmup_steps", 2000, "Env steps before updates start.")
_STEPS = flags.DEFINE_integer("timed_steps", 2000, "Env steps timed after warm-up (x1000).")
_REPEAT = flags.DEFINE_integer("action_repeat", 2, "Action repeat of every end-to-end run.")
_BF16 = flags.DEFINE_bool("bf16", False, "Also measure our learner and trainer with agent.bf16.")
_AGENT_CONFIG = config_flags.DEFINE_config_file(
    "agent_config", None, "Learner rows time this config file's agent section (e.g. "
    "configs/gac_plus.py, overridable as --agent_config.agent.x=...) instead of the base config's "
    "MLPs of --width; its agent.name and agent.bf16 come from --agents and --bf16.")

HUMANOID = (67, 21)  # humanoid-run observation and action sizes


def sac_update_gflop(obs_dim: int, act_dim: int, width: int, batch: int, critics: int = 2) -> float:
    """Matmul work of one SAC/GAC update (two hidden layers), counting only what autograd runs:
    actor on obs and next_obs, three critic-ensemble forwards (target, online, actor loss), the
    critics' weight and hidden-layer input gradients, the actor loss's input gradients through
    the critics, and the actor's backward."""
    actor = obs_dim * width + width * width + width * 2 * act_dim
    critic = (obs_dim + act_dim) * width + width * width + width
    macs = (2 * actor + 3 * critics * critic + critics * critic + critics * (width * width + width)
            + critics * critic + actor + width * width + width * 2 * act_dim)
    return 2 * batch * macs / 1e9


def matmul_gflops() -> float:
    """fp32 GFLOP/s of a batch x width x width matmul right now: the learner's speed of light."""
    import torch

    a, w = torch.randn(_BATCH.value, _WIDTH.value), torch.randn(_WIDTH.value, _WIDTH.value)
    for _ in range(20):
        a @ w
    start = time.perf_counter()
    for _ in range(300):
        a @ w
    return 300 * 2 * _BATCH.value * _WIDTH.value ** 2 / (time.perf_counter() - start) / 1e9


def learner_agent_config() -> ml_collections.ConfigDict:
    """The agent section the learner rows time: --agent_config's, or the base config's with MLPs
    of --width."""
    from gac_dmc.config import base_config

    if _AGENT_CONFIG.value is None:
        config = base_config().agent
        config.hidden_dims = (_WIDTH.value, _WIDTH.value)
        return config
    return _AGENT_CONFIG.value.agent


def learner_label() -> str:
    """The networks a learner row timed: the base MLPs' widths, or the config file and overrides."""
    if _AGENT_CONFIG.value is None:
        return f"{_WIDTH.value}-{_WIDTH.value}"
    prefix = "--agent_config."
    overrides = [a.removeprefix(prefix) for a in sys.argv if a.startswith(prefix)]
    return " ".join([os.path.basename(config_flags.get_config_filename(flags.FLAGS["agent_config"])), *overrides])


def learner_updates_per_second(agent_name: str, obs_dim: int, act_dim: int, bf16: bool = False
                               ) -> tuple[list[float], list[float]]:
    """Updates/s of agent.update on batches sampled from a filled replay, as the trainer does,
    and the matmul floor in updates/s measured just before each repeat (base MLPs only)."""
    import torch
    from ml_collections import ConfigDict

    from gac_dmc.agents import make_agent
    from gac_dmc.replay import ReplayBuffer

    torch.set_num_threads(_THREADS.value)
    config = learner_agent_config()
    config.name, config.bf16 = agent_name, bf16
    agent = make_agent(ConfigDict(config), obs_dim, act_dim, device="cpu", seed=0)
    replay = ReplayBuffer(20_000, obs_dim, act_dim, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20_000):
        replay.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim), rng.uniform(), 1.0,
                   rng.normal(size=obs_dim), False)
    for _ in range(30):
        agent.update(replay.sample(_BATCH.value, config.n_step))
    rates, floors = [], []
    flop = sac_update_gflop(obs_dim, act_dim, _WIDTH.value, _BATCH.value)
    for _ in range(_REPEATS.value):
        if _AGENT_CONFIG.value is None:  # the matmul count knows only the base MLPs
            floors.append(matmul_gflops() / flop)
        start = time.perf_counter()
        for _ in range(_UPDATES.value):
            agent.update(replay.sample(_BATCH.value, config.n_step))
        rates.append(_UPDATES.value / (time.perf_counter() - start))
    return rates, floors


def ours_end_to_end(task: str, agent: str, bf16: bool = False) -> float:
    """Env steps/s of the real trainer after warm-up, from its own metric rows."""
    with tempfile.TemporaryDirectory() as workdir:
        total = _WARMUP.value + _STEPS.value
        cmd = [sys.executable, "-m", "gac_dmc.train", f"--config={REPO}/configs/base.py:{task}",
               f"--workdir={workdir}/run", f"--config.agent.name={agent}",
               f"--config.agent.hidden_dims={_WIDTH.value},{_WIDTH.value}",
               f"--config.batch_size={_BATCH.value}", f"--config.warmup_steps={_WARMUP.value}",
               f"--config.num_env_steps={total}", f"--config.eval_interval={total}",
               f"--config.checkpoint_interval={total}", f"--config.num_threads={_THREADS.value}",
               f"--config.action_repeat={_REPEAT.value}", "--config.log_to_console=false",
               f"--config.agent.bf16={bf16}"]
        subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
        rows = [json.loads(line) for line in open(f"{workdir}/run/metrics/train.jsonl")]
    timed = [r["steps_per_second"] for r in rows if r["step"] > _WARMUP.value]
    return statistics.mean(timed)


def sb3_end_to_end(task: str) -> float:
    """Env steps/s of Stable-Baselines3 SAC at the same sizes, batch, update ratio and repeat."""
    import gymnasium as gym
    import torch

    from gac_dmc.envs import suite_task
    from gac_dmc.gl import select_mujoco_gl

    select_mujoco_gl()  # before dm_control is imported, as the entry points do
    from dm_control import suite
    from shimmy import DmControlCompatibilityV0
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(_THREADS.value)
    repeat = _REPEAT.value

    class ActionRepeat(gym.Wrapper):
        def step(self, action):
            total = 0.0
            for _ in range(repeat):
                obs, reward, terminated, truncated, info = self.env.step(action)
                total += reward
                if terminated or truncated:
                    break
            return obs, total, terminated, truncated, info

    domain, name = suite_task(task)
    env = ActionRepeat(gym.wrappers.FlattenObservation(
        DmControlCompatibilityV0(suite.load(domain, name, task_kwargs={"random": 0}))))
    warmup_agent_steps = _WARMUP.value // repeat

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == warmup_agent_steps:
                self.start = time.perf_counter()
            return True

    clock = Clock()
    model = SB3SAC("MlpPolicy", env, batch_size=_BATCH.value, learning_starts=warmup_agent_steps,
                   train_freq=1, gradient_steps=repeat, buffer_size=100_000, device="cpu",
                   policy_kwargs={"net_arch": [_WIDTH.value, _WIDTH.value]}, seed=0)
    model.learn(total_timesteps=(_WARMUP.value + _STEPS.value) // repeat, callback=clock)
    return _STEPS.value / (time.perf_counter() - clock.start)


def peak_memory_1m_humanoid() -> dict[str, float]:
    """Peak RSS of the two kinds of process a 1M-step humanoid run has: one that trains with a
    full 1M replay and saves a full checkpoint, and one that resumes from it and saves again."""
    common = f"""
import resource, sys, time, numpy as np
from ml_collections import ConfigDict
from gac_dmc.agents import make_agent
from gac_dmc.checkpointing import CheckpointStore
from gac_dmc.config import base_config
from gac_dmc.replay import ReplayBuffer
obs, act = {HUMANOID}
agent = make_agent(ConfigDict(base_config().agent), obs, act, device="cpu", seed=0)
replay = ReplayBuffer(1_000_000, obs, act, seed=0)
store = CheckpointStore(sys.argv[1], max_to_keep=2)
"""
    fill = """
for key, array in replay._data.items():
    for start in range(0, len(array), 100_000):
        array[start:start + 100_000] = np.random.default_rng(start).standard_normal(
            array[start:start + 100_000].shape, dtype=np.float32)
replay._size = replay.capacity
t = time.time(); store.save(1, {"agent": agent.state(), "replay": replay.state()}, {})
print(replay.nbytes / 1e9, time.time() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6)
"""
    resume = """
t = time.time(); tree, _ = store.restore(1); replay.load_state(tree["replay"]); del tree
restore_s = time.time() - t
store.save(2, {"agent": agent.state(), "replay": replay.state()}, {})
print(restore_s, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6)
"""
    with tempfile.TemporaryDirectory() as d:
        first = subprocess.run([sys.executable, "-c", common + fill, d], capture_output=True,
                               text=True, cwd=REPO, check=True).stdout.split()
        second = subprocess.run([sys.executable, "-c", common + resume, d], capture_output=True,
                                text=True, cwd=REPO, check=True).stdout.split()
    replay_gb, save_s, train_peak = map(float, first)
    restore_s, resume_peak = map(float, second)
    return {"replay_gb": replay_gb, "save_s": save_s, "train_peak_gb": train_peak,
            "restore_s": restore_s, "resume_peak_gb": resume_peak}


def median(values: list[float]) -> float:
    return statistics.median(values)


def main(argv: list[str]) -> None:
    del argv
    logging.set_verbosity(logging.WARNING)  # dm_control's INFO lines would bury the results
    unknown = sorted(set(_PARTS.value) - set(PARTS))
    if unknown:
        sys.exit(f"bench/speed.py: error: unknown --parts {', '.join(unknown)}; choose from "
                 f"{', '.join(PARTS)}")
    if "sb3" in _PARTS.value:
        try:
            import stable_baselines3  # noqa: F401
            if importlib.util.find_spec("shimmy") is None:  # importing it would start dm_control
                raise ImportError("No module named 'shimmy'")
        except ImportError as e:
            sys.exit(f"bench/speed.py: error: --parts=sb3 needs the bench extra ({e}): "
                     ".venv/bin/pip install -c constraints.txt -e '.[bench]', or leave sb3 out of "
                     "--parts")
    from gac_dmc.agents import unknown_agent
    from gac_dmc.cli import flag_argument
    from gac_dmc.config import ConfigError, require_config_file

    if problem := unknown_agent(_AGENTS.value):
        sys.exit(f"bench/speed.py: error: {problem}")
    from gac_dmc.envs import suite_task

    try:
        for task in _TASKS.value if {"end_to_end", "sb3"} & set(_PARTS.value) else ():
            suite_task(task)
    except ValueError as e:
        sys.exit(f"bench/speed.py: error: {e}")
    small = [f"--{f.name}={f.value}" for f in (_THREADS, _WIDTH, _BATCH, _UPDATES, _REPEATS,
                                                 _STEPS, _REPEAT) if f.value < 1]
    small += [f"--warmup_steps={_WARMUP.value}"] if _WARMUP.value < 0 else []
    if small:
        sys.exit(f"bench/speed.py: error: {', '.join(small)}: sizes, counts and threads must be "
                 "positive (--warmup_steps >= 0)")

    agent_config = flag_argument(sys.argv, "agent_config")
    try:
        if agent_config is not None:
            require_config_file("agent_config", agent_config)
    except ConfigError as e:
        sys.exit(f"bench/speed.py: error: {e}")
    import torch

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, threads {_THREADS.value}; load before: "
          f"{os.getloadavg()[0]:.2f}")
    parts = set(_PARTS.value)
    if "learner" in parts:
        flop = sac_update_gflop(*HUMANOID, _WIDTH.value, _BATCH.value)
        for agent in _AGENTS.value:
            for bf16 in (False, True) if _BF16.value else (False,):
                rates, floors = learner_updates_per_second(agent, *HUMANOID, bf16)
                line = (f"learner {agent}{' bf16' if bf16 else ''} humanoid sizes (obs "
                        f"{HUMANOID[0]}, act {HUMANOID[1]}, {learner_label()}, batch "
                        f"{_BATCH.value}): median "
                        f"{median(rates):.1f} updates/s  (runs: "
                        f"{', '.join(f'{r:.1f}' for r in rates)})")
                if floors:
                    line += (f"; fp32 matmul floor {median(floors):.1f} updates/s ({flop:.3f} "
                             f"GFLOP/update), learner at "
                             f"{100 * median(rates) / median(floors):.0f}% of it")
                print(line)
    if parts & {"end_to_end", "sb3"}:
        for task in _TASKS.value:
            results: dict[str, list[float]] = {}
            for _ in range(_REPEATS.value):  # interleaved, so load drifts hit every column alike
                if "end_to_end" in parts:
                    for agent in _AGENTS.value:
                        results.setdefault(agent, []).append(ours_end_to_end(task, agent))
                        if _BF16.value:
                            results.setdefault(f"{agent}_bf16", []).append(
                                ours_end_to_end(task, agent, bf16=True))
                if "sb3" in parts:
                    results.setdefault("sb3_sac", []).append(sb3_end_to_end(task))
            med = {k: median(v) for k, v in results.items()}
            line = ", ".join(f"{k} {v:.1f}" for k, v in med.items())
            print(f"end-to-end {task} (action repeat {_REPEAT.value}, 1 update per env step), "
                  f"median env steps/s: {line}")
            if "sb3_sac" in med:
                for name in med:
                    if name != "sb3_sac":
                        print(f"  {name} / sb3 SAC = {med[name] / med['sb3_sac']:.2f}x")
            if "gac" in med and "sac" in med:
                print(f"  gac exploration cost over sac: {100 * (1 - med['gac'] / med['sac']):.1f}%")
    if "memory" in parts:
        m = peak_memory_1m_humanoid()
        print(f"1M humanoid transitions: replay {m['replay_gb']:.3f} GB; peak RSS of a process "
              f"with GAC, the full replay and a full checkpoint save {m['train_peak_gb']:.2f} GB "
              f"(save {m['save_s']:.1f} s); of one that resumes from it and saves again "
              f"{m['resume_peak_gb']:.2f} GB (restore {m['restore_s']:.1f} s)")
    print(f"max RSS of this process: "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    from gac_dmc.cli import run_app

    run_app(main, "bench/speed.py")
