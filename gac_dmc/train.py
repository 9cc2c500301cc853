"""Trains an agent on a dm_control task: `python -m gac_dmc.train --config=configs/walker.py`.

Rerunning the same command on the same workdir resumes from the newest full checkpoint; SIGTERM and
SIGINT save one and exit with 128 + the signal number. See WORKSPACE.md for what is written where.
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import math
import os
import signal
import sys
import time
from typing import Any, NoReturn

import numpy as np
from absl import flags, logging
from ml_collections import ConfigDict, config_flags

from gac_dmc.cli import flag_argument, run_app, unknown_field_message
from gac_dmc.config import ConfigError, config_to_dict, require_config_file, validate
from gac_dmc.device import resolve_device, slow_bf16_warning
from gac_dmc.gl import select_mujoco_gl
from gac_dmc.kill_points import kill_at
from gac_dmc.metrics import first_reward_step
from gac_dmc.progress import RemainingTime
from gac_dmc.workdir import (LinkInRunFolder, LockHeld, RunPaths, describe_changes,
                             prepare_workdir, record_config_change, run_folder,
                             write_json_atomic)


def define_flags() -> None:
    """The trainer's flags, defined when it runs: ml_collections applies the --config.<field>
    overrides while defining --config, so a bad one ends the program here, never on import."""
    try:
        given = flag_argument(sys.argv, "config")
        if given is not None:
            require_config_file("config", given)
        config_flags.DEFINE_config_file(
            "config", "configs/walker.py",
            "Config file, optionally with an argument: configs/humanoid.py:run.")
    except ConfigError as e:
        sys.exit(f"gac_dmc.train: error: {e}")
    except (AttributeError, KeyError) as e:
        sys.exit(f"gac_dmc.train: error: {unknown_field_message(e)}")
    except (ValueError, TypeError) as e:
        sys.exit(f"gac_dmc.train: error: bad --config override: {e}")
    flags.DEFINE_string("workdir", None, "Run folder; default runs/<task>/<agent>/seed<seed>.")
    flags.DEFINE_bool("allow_config_change", False,
                      "Resume even if the config differs from the run's config.json.")


def default_workdir(config: ConfigDict) -> str:
    """--workdir's default: the config's run under runs/."""
    return run_folder("runs", config.task, config.agent.name, config.seed)


class Diverged(RuntimeError):
    """A loss or parameter became NaN or infinite; nothing non-finite is checkpointed."""


# Fields whose change leaves every trained step as it was: what is saved and when, and the budget.
HISTORY_NEUTRAL = {"num_env_steps", "eval_interval", "checkpoint_interval", "keep_checkpoints"}


class StopRequest:
    """The first SIGTERM or SIGINT, acted on between agent steps. Installed when the trainer
    starts, so that one arriving while it builds and restores is not lost either (a
    KeyboardInterrupt raised inside a gc callback would be printed and dropped)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def install(self) -> None:
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, self._record)

    def _record(self, signum: int, _frame) -> None:
        if self.signum is None:  # a second signal changes nothing
            self.signum = signum


class Trainer:
    """Owns one run: environment, agent, replay, checkpoints and metrics, and the training loop."""

    def __init__(self, config: ConfigDict, paths: RunPaths, config_change: dict[str, list],
                 stop: StopRequest | None = None):
        import torch

        from gac_dmc import rng
        from gac_dmc.agents import make_agent
        from gac_dmc.checkpointing import CheckpointStore
        from gac_dmc.envs import make_env
        from gac_dmc.replay import ReplayBuffer

        self.config, self.paths = config, paths
        self.config_change = config_change  # allowed by --allow_config_change; {} for none
        self.stop = stop or StopRequest()  # main's, installed; tests that make a Trainer: none
        # Auto leaves a core for the env, the evaluator and the OS: oversubscribed torch threads
        # slow a run several-fold.
        threads = config.num_threads or max(1, min(4, len(os.sched_getaffinity(0)) - 1))
        torch.set_num_threads(threads)
        device = resolve_device(config.device)
        # Before seeding: importing orbax draws from numpy's global generator, so seeding after
        # it makes a run the same whether or not its process imported orbax before.
        self.full_store = CheckpointStore(paths.checkpoints, max_to_keep=config.keep_checkpoints)
        try:  # what is opened before a failure is closed: the stores, then the env
            self.policy_store = CheckpointStore(paths.policy)
            rng.seed_global_rngs(config.seed)
            self.env = make_env(config.task, config.seed, config.action_repeat)
            kill_at("start")
            obs_dim = self.env.observation_spec().shape[0]
            act_dim = self.env.action_spec().shape[0]
            self.agent = make_agent(config.agent, obs_dim, act_dim, device=device, seed=config.seed)
            self.replay = ReplayBuffer(config.replay_capacity, obs_dim, act_dim, seed=config.seed)
        except BaseException:
            self.close()
            raise
        self.updates_per_agent_step = int(config.updates_per_env_step * config.action_repeat)
        self.loop = {"env_steps": 0, "episode": 0, "episode_return": 0.0, "episode_length": 0,
                     "needs_reset": True, "obs": None, "sums": {}, "counts": {}}
        if config.update_schedule == "blocks":
            self.loop["deferred_steps"] = 0  # agent steps whose updates wait for the block's end
        self.metadata = {"config": config_to_dict(config), "obs_dim": obs_dim, "act_dim": act_dim,
                         "device": device, "threads": threads}
        self.remaining = RemainingTime(config.warmup_steps, config.num_env_steps)
        self._eta_pending: tuple[int, float] = (0, 0.0)  # env steps and seconds not yet recorded
        self._block_ended = False
        # The file is the whole state, kept out of checkpoints: `restore` drops one recorded
        # after the step it resumes from, and the run records its own first reward again.
        self._first_reward_seen = os.path.exists(paths.first_reward)

    # ---- checkpoints -------------------------------------------------------------------------
    def _finite(self, agent_tree: dict[str, Any]) -> dict[str, Any]:
        """The agent's saved tree, after checking that its networks hold no NaN or inf and give
        none at the newest observation (a run resumed from them would diverge at once)."""
        env_steps = self.loop["env_steps"]
        for name in ("actor", "critic"):
            for key, array in agent_tree[name].items():
                if not np.isfinite(array).all():
                    raise self._diverged(f"non-finite {name} parameter {key}", env_steps)
        broken = self.loop["obs"] is not None and self.agent.nonfinite_output(self.loop["obs"])
        if broken:
            raise self._diverged(f"the {broken}'s output became non-finite", env_steps)
        return agent_tree

    def save_full(self) -> None:
        from gac_dmc import rng

        agent_state = self._finite(self.agent.state())
        self.metrics.sync()  # rows up to this step must be on disk before the checkpoint claims them
        tree = {"agent": agent_state, "replay": self.replay.state(),
                "env": self.env.get_state(), "loop": self.loop, "rng": rng.global_rng_state()}
        step = self.loop["env_steps"]
        self.full_store.save(step, tree, {**self.metadata, "env_steps": step, "kind": "full"})

    def save_policy(self) -> None:
        step = self.loop["env_steps"]
        if step not in self.policy_store.steps():  # a resumed run rewrites nothing already there
            self.policy_store.save(step, self._finite(self.agent.policy_state()),
                                   {**self.metadata, "env_steps": step, "kind": "policy"})

    def restore(self) -> int:
        """Loads the newest readable full checkpoint; returns its env step (0 when starting fresh)."""
        from gac_dmc import rng
        from gac_dmc.checkpointing import CheckpointError, IncompatibleCheckpoint

        steps = self.full_store.steps()
        for step in reversed(steps):
            try:
                tree, meta = self.full_store.restore(step)
            except IncompatibleCheckpoint:
                raise
            except CheckpointError as e:
                moved = self.full_store.quarantine(step)
                then = (" and falling back to the previous full checkpoint" if step != steps[0]
                        else "; no full checkpoint is left to resume from: training from env step "
                        "0 again")
                print(f"warning: {e}; moved it to {moved}{then}", file=sys.stderr, flush=True)
                continue
            self._check_change_at(step)
            try:
                self.agent.load_state(tree["agent"])
                self.replay.load_state(tree["replay"])
                self.env.set_state(tree["env"])
            except (KeyError, ValueError) as e:
                raise IncompatibleCheckpoint(
                    f"full checkpoint {step} does not fit this config or gac_dmc: {e}") from None
            rng.set_global_rng_state(tree["rng"])
            self.loop = tree["loop"]
            if self.config.update_schedule == "blocks":  # also after a switch from interleaved
                self.loop.setdefault("deferred_steps", 0)
            elif self.loop.pop("deferred_steps", 0):
                raise IncompatibleCheckpoint(
                    f"full checkpoint {step} was saved inside an update block, with updates "
                    "still owed; resume it with --config.update_schedule=blocks")
            self._forget_first_reward_after(step)
            self._first_reward_from_replay()
            self._log(f"resumed from full checkpoint at env step {step}")
            saved_on, now_on = str(meta.get("device", "cpu")), self.metadata["device"]
            if saved_on.split(":")[0] != now_on.split(":")[0]:
                print(f"warning: full checkpoint {step} was trained on {saved_on} and the run goes "
                      f"on on {now_on}, whose random generator is another algorithm: the agent's "
                      "draws from here on are seeded from the saved ones, not continued (pin "
                      "--config.device to keep one)", file=sys.stderr, flush=True)
            return step
        if os.path.exists(self.paths.forked_from):  # policies and scores up to the fork are there
            raise IncompatibleCheckpoint(
                f"{self.paths.checkpoints} holds no readable full checkpoint, and this folder is a "
                "fork (forked_from.json): training from step 0 would mix two histories; fork the "
                "run again into a new folder")
        self._check_change_at(0)
        self._forget_first_reward_after(0)
        return 0

    def _check_change_at(self, step: int) -> None:
        """Refuses a config change that would retrain steps the old config already trained and
        saved policies of: those would stay, scored, beside a history that no longer made them."""
        from gac_dmc.checkpointing import IncompatibleCheckpoint

        if self.config.num_env_steps < step:
            raise IncompatibleCheckpoint(
                f"the run resumes from env step {step}, above num_env_steps "
                f"{self.config.num_env_steps}: keep a budget of at least {step}, or fork the run "
                "at a full checkpoint within the new budget (python -m gac_dmc.fork)")
        if set(self.config_change) <= HISTORY_NEUTRAL:
            return  # the steps are trained again as they were: their saved policies still fit
        later = [t for t in self.policy_store.steps() if t > step]
        if later:
            saved = (f"policy checkpoint {later[0]}" if len(later) == 1 else
                     f"policy checkpoints {later[0]}-{later[-1]}")
            what = f"{saved} of the config before the change would stay beside the new training"
            if step == 0:  # no full checkpoint: nothing to fork
                raise IncompatibleCheckpoint(
                    f"the run has no full checkpoint to resume from, and {what}; train the changed "
                    "config in a new folder")
            raise IncompatibleCheckpoint(
                f"the run resumes from env step {step}, and {what}; fork it there (python -m "
                f"gac_dmc.fork --run={self.paths.root} --step={step} --workdir=<new folder>) and "
                "train the fork with the change")

    def _forget_first_reward_after(self, step: int) -> None:
        """A first reward recorded after the checkpoint belongs to a history the resume discards
        (one taken on other threads or hardware may not come back): it is recorded anew."""
        if self._first_reward_seen and (first_reward_step(self.paths.first_reward) or 0) > step:
            os.unlink(self.paths.first_reward)
            self._first_reward_seen = False

    def _first_reward_from_replay(self) -> None:
        """A restored history with a reward and no record of it (a run from before records were
        kept, or whose record was deleted) gets its record from the replay, which still holds the
        start of the run unless the ring has overwritten it; without pi_E's state then."""
        c = self.config
        # Without a reward in the replay the run is taken not to have seen one: only a run from
        # before records were kept, whose rewards the ring has all overwritten, is then wrong.
        found = None if self._first_reward_seen else self.replay.first_reward()
        if found is None:
            return
        self._first_reward_seen = True
        held, episodes_before, reward = found
        if self.loop["env_steps"] // c.action_repeat > len(self.replay):
            self._log("the replay holds a reward but no longer the start of the run: no "
                      "first-reward record")
            return
        write_json_atomic(self.paths.first_reward, {
            "env_steps": (held + 1) * c.action_repeat, "episode": episodes_before + 1,
            "reward": reward, "warmup": held * c.action_repeat < c.warmup_steps,
            "from_replay": True})

    # ---- loop ----------------------------------------------------------------------------------
    def _log(self, message: str) -> None:
        if self.config.log_to_console:
            c = self.config
            print(f"[{c.task} {c.agent.name} seed {c.seed}] {message}", flush=True)

    def _accumulate(self, info: dict[str, float]) -> None:
        sums, counts = self.loop["sums"], self.loop["counts"]
        for key, value in info.items():
            sums[key] = sums.get(key, 0.0) + value
            counts[key] = counts.get(key, 0) + 1

    def _time_update_step(self, repeats: int = 10) -> float | None:
        """Seconds an update-phase env step adds to a warm-up one (exploration acting and the
        updates), timed on a copy of the agent with batches of its own: training is unchanged."""
        c, agent = self.config, copy.deepcopy(self.agent)
        rng = np.random.default_rng(0)
        seconds = []
        for _ in range(repeats + 1):  # the first one pays for allocations
            start = time.perf_counter()
            try:
                agent.act(self.loop["obs"], "explore", 0)
                for _ in range(self.updates_per_agent_step):
                    agent.update(self.replay.sample(c.batch_size, c.agent.n_step, rng=rng))
            except FloatingPointError:  # the copy diverged: the run says so if it does too
                break
            seconds.append(time.perf_counter() - start)
        if len(seconds) < 2:
            return None  # timed again at the next episode's end
        return sum(seconds[1:]) / (len(seconds) - 1) / c.action_repeat

    def _end_episode(self) -> None:
        c, loop = self.config, self.loop
        loop["episode"] += 1
        self.agent.on_episode_end(loop["env_steps"])
        now = time.time()
        steps_done = loop["env_steps"] - self._clock_steps
        row = {"step": loop["env_steps"], "episode": loop["episode"],
               "episode_return": loop["episode_return"], "episode_length": loop["episode_length"],
               **{k: s / loop["counts"][k] for k, s in sorted(loop["sums"].items())},
               "steps_per_second": steps_done / max(now - self._clock, 1e-9),
               "elapsed_s": now - self._start_time}
        self.metrics.write(row)
        self._eta_pending = (self._eta_pending[0] + steps_done,
                             self._eta_pending[1] + now - self._clock)
        # Under update blocks an episode may hold no updates: the ETA is given whole blocks.
        if (c.update_schedule == "interleaved" or loop["env_steps"] <= c.warmup_steps
                or self._block_ended):
            self.remaining.record(loop["env_steps"], *self._eta_pending)
            self._eta_pending, self._block_ended = (0, 0.0), False
        if (self.remaining.timed_extra_step_seconds is None and len(self.replay) >= c.batch_size
                and loop["env_steps"] < c.warmup_steps):
            self.remaining.timed_extra_step_seconds = self._time_update_step()
        self._log(f"{loop['env_steps']}/{c.num_env_steps} env steps | episode "
                  f"{loop['episode']} return {loop['episode_return']:.1f} | "
                  f"{row['steps_per_second']:.1f} env steps/s | "
                  f"{self.remaining.describe(loop['env_steps'])}")
        self._clock, self._clock_steps = time.time(), loop["env_steps"]  # the timing excluded
        loop.update(sums={}, counts={}, needs_reset=True)

    def _record_first_reward(self, reward: float, warmup: bool, info: dict[str, float]) -> None:
        """When a sparse task first paid off, and how the agent explored at that action."""
        loop = self.loop
        write_json_atomic(self.paths.first_reward, {
            **info, "env_steps": loop["env_steps"], "episode": loop["episode"] + 1,
            "reward": reward, "warmup": warmup})
        self._first_reward_seen = True

    def _agent_step(self) -> None:
        c, loop = self.config, self.loop
        if loop["needs_reset"]:
            loop.update(obs=self.env.reset().observation, needs_reset=False, episode_return=0.0,
                        episode_length=0)
        warmup = loop["env_steps"] < c.warmup_steps
        try:
            action, info = self.agent.act(loop["obs"], "warmup" if warmup else "explore",
                                          loop["env_steps"] - c.warmup_steps)
        except FloatingPointError as e:
            raise self._diverged(str(e), loop["env_steps"]) from None
        if not np.isfinite(action).all():  # the last update made the actor's output non-finite
            raise self._diverged(f"the action became {action[~np.isfinite(action)][0]}",
                                 loop["env_steps"])
        time_step = self.env.step(action)
        self.replay.add(loop["obs"], action, time_step.reward, time_step.discount,
                        time_step.observation, time_step.last())
        loop["obs"] = time_step.observation
        loop["env_steps"] += c.action_repeat
        loop["episode_return"] += float(time_step.reward)
        loop["episode_length"] += self.env.last_control_steps()
        # As the replay stores it: a float64 reward that rounds to 0 is no reward to the learner.
        if not self._first_reward_seen and np.float32(time_step.reward) != 0:
            self._record_first_reward(float(time_step.reward), warmup, info)
        self._accumulate(info)
        if loop["env_steps"] >= c.warmup_steps:
            if c.update_schedule == "interleaved":
                self._update(loop["env_steps"])
            else:
                loop["deferred_steps"] += 1
                if self._block_ends(loop["env_steps"]):
                    self._update_block()
        if time_step.last():
            self._end_episode()

    def _update(self, env_steps: int) -> None:
        """The updates owed for the agent step that reached `env_steps`, after the periodic reset
        when one falls on it."""
        c = self.config
        before = env_steps - c.action_repeat
        if c.reset_interval and before > c.warmup_steps and before % c.reset_interval == 0:
            # Before this step's updates: a checkpoint at step `before` holds the networks
            # trained up to it (or the block's deferred steps), and a run resumed from it draws
            # the same reset.
            self.agent.reset_networks()
        for _ in range(self.updates_per_agent_step):
            info = self.agent.update(self.replay.sample(c.batch_size, c.agent.n_step))
            for key, value in info.items():
                if not math.isfinite(value):
                    raise self._diverged(f"{key} became {value}", env_steps)
            self._accumulate(info)

    @staticmethod
    def _diverged(what: str, env_steps: int) -> Diverged:
        return Diverged(f"{what} at env step {env_steps}; no checkpoint written after the last "
                        "finite one")

    def _block_ends(self, env_steps: int) -> bool:
        """Whether a block of update_schedule="blocks" ends at `env_steps`: every
        update_block_steps past warm-up (whose last step only starts the first), and at the end."""
        since = env_steps - self.config.warmup_steps
        return ((since > 0 and since % self.config.update_block_steps == 0)
                or env_steps >= self.config.num_env_steps)

    def _update_block(self) -> None:
        """The updates deferred while the block was collected, each agent step's in turn: the
        updates and resets of the interleaved schedule in its order, drawn from the whole block."""
        loop, repeat = self.loop, self.config.action_repeat
        self._block_ended = True
        while loop["deferred_steps"]:
            self._update(loop["env_steps"] - (loop["deferred_steps"] - 1) * repeat)
            loop["deferred_steps"] -= 1

    def _stopped(self) -> int:
        self._log(f"stopped by signal {self.stop.signum} at env step {self.loop['env_steps']}; "
                  "rerun the same command to resume")
        return 128 + self.stop.signum

    def run(self) -> int:
        """Trains to num_env_steps; returns the exit code (0, or 128 + signal when interrupted)."""
        from gac_dmc.metrics import MetricsWriter

        c = self.config
        try:
            # restore may record the first reward before MetricsWriter makes the folder
            os.makedirs(os.path.dirname(self.paths.first_reward), exist_ok=True)
            start = self.restore()
            if self.config_change:
                record_config_change(self.paths, self.config, self.config_change)
                self._log(f"config changed on resume: {describe_changes(self.config_change)}")
            if self.stop.signum is not None:  # while starting: nothing trained, nothing to save
                return self._stopped()
            self.metrics = MetricsWriter(self.paths.train_metrics, self.paths.train_tensorboard,
                                         start)
            self._start_time = self._clock = time.time()
            self._clock_steps = start
            if start == 0:
                self.save_policy()  # the untrained policy: learning curves start at step 0
            while self.loop["env_steps"] < c.num_env_steps and self.stop.signum is None:
                self._agent_step()
                step = self.loop["env_steps"]
                if step % c.eval_interval == 0 or step == c.num_env_steps:
                    self.save_policy()
                if step % c.checkpoint_interval == 0 or step == c.num_env_steps:
                    self.save_full()
                kill_at("step", step)
            if self.stop.signum is not None:
                if self.loop["env_steps"] not in self.full_store.steps():
                    self.save_full()
                return self._stopped()
            write_json_atomic(self.paths.done, {
                "env_steps": self.loop["env_steps"],
                "finished_at": datetime.datetime.now(datetime.timezone.utc).isoformat()})
            self._log(f"done: {self.loop['env_steps']} env steps")
            return 0
        finally:
            self.close()

    def close(self) -> None:
        """Closes the metric logs, checkpoint stores and env, those opened so far."""
        for name in ("metrics", "full_store", "policy_store", "env"):
            if hasattr(self, name):
                getattr(self, name).close()


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        sys.exit(f"gac_dmc.train: error: unexpected arguments {argv[1:]}; use --flag=value")
    stop = StopRequest()
    stop.install()
    logging.set_verbosity(logging.WARNING)  # library INFO lines would bury the progress lines
    select_mujoco_gl()  # a bad MUJOCO_GL: run_app's one line
    try:
        config = flags.FLAGS.config
        config.task  # a config file that failed to load raises here
    except (OSError, AttributeError) as e:
        sys.exit("gac_dmc.train: error: " + " ".join(str(e).split()))
    try:
        validate(config)
        device = resolve_device(config.device)  # here, not on a sweep's host, which may lack it
        paths, _lock, changed = prepare_workdir(
            config, flags.FLAGS.workdir or default_workdir(config), flags.FLAGS.allow_config_change)
    except (ConfigError, LockHeld, LinkInRunFolder) as e:
        sys.exit(f"gac_dmc.train: error: {e}")
    if os.path.exists(paths.done):
        # A sweep resuming some runs under a change reaches its finished ones too: not an error.
        kept = (f"; the config change ({describe_changes(changed)}) does not apply to a finished "
                "run: fork it (python -m gac_dmc.fork) to train on under it" if changed else "")
        print(f"{paths.root} already finished ({paths.done}); nothing to do{kept}")
        return
    warning = slow_bf16_warning(config.agent.bf16, device)
    if warning:
        print(f"gac_dmc.train: warning: {warning}", file=sys.stderr, flush=True)
    from gac_dmc.checkpointing import CheckpointWriteError, IncompatibleCheckpoint
    from gac_dmc.metrics import RowsError

    if stop.signum is not None:  # the rest of the start-up (torch, the restore) takes seconds
        print(f"stopped by signal {stop.signum} before training started; rerun the same command "
              "to resume", flush=True)
        sys.exit(128 + stop.signum)
    with contextlib.suppress(FileNotFoundError):
        os.remove(paths.failed)  # an earlier start's; this one may get further
    try:
        sys.exit(Trainer(config, paths, changed, stop).run())
    except (Diverged, IncompatibleCheckpoint, RowsError, LinkInRunFolder) as e:
        fail(paths, f"gac_dmc.train: error: {e}")
    except (CheckpointWriteError, OSError) as e:
        fail(paths, f"gac_dmc.train: error: {e}; earlier checkpoints are intact: free space or fix "
                    "permissions, then rerun the same command to resume")
    except MemoryError as e:  # numpy's message names the array: the replay buffer, as a rule
        fail(paths, f"gac_dmc.train: error: out of memory ({e}); free memory and rerun, or "
                    "start a new run with a smaller --config.replay_capacity")


def fail(paths: RunPaths, message: str) -> NoReturn:
    """Ends the trainer with its one-line error, which FAILED keeps for launch/status.py."""
    with contextlib.suppress(OSError):  # a full disk may not take even this
        write_json_atomic(paths.failed, {
            "error": message,
            "failed_at": datetime.datetime.now(datetime.timezone.utc).isoformat()})
    sys.exit(message)


if __name__ == "__main__":
    define_flags()
    run_app(main, "gac_dmc.train")
