"""dm_env wrappers over dm_control suite tasks: flat float32 observations, actions in [-1, 1],
action repeat, and an exact snapshot of the simulator for resuming mid-episode."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

import dm_env
from dm_env import specs

from gac_dmc.gl import select_mujoco_gl
from gac_dmc.rng import mt19937_from_tree, mt19937_to_tree

class _DropSuiteModelDeprecations(logging.Filter):
    """MuJoCo's compiler warns that dm_control's own cheetah model uses `settotalmass`, at every
    load of it: a line on every cheetah process's stderr that no user can act on."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "compiler attribute 'settotalmass' is deprecated" not in record.getMessage()


def _suite():
    """dm_control's suite, imported on first use: it fixes its GL backend from MUJOCO_GL when
    imported, so the backend is chosen just before."""
    select_mujoco_gl()
    from dm_control import suite

    absl_logger = logging.getLogger("absl")  # dm_control reports MuJoCo's warnings through it
    if not any(isinstance(f, _DropSuiteModelDeprecations) for f in absl_logger.filters):
        absl_logger.addFilter(_DropSuiteModelDeprecations())
    return suite


def suite_tasks() -> list[str]:
    """All dm_control suite tasks as "domain-task" names."""
    return [f"{domain}-{task}" for domain, task in _suite().ALL_TASKS]


def published_task(task: str) -> str:
    """finger-turn_hard -> finger-turn-hard: the one spelling of a task in results, plots and
    anchors, with hyphens where dm_control writes underscores, as papers do."""
    domain, _, name = task.partition("-")
    return f"{domain}-{name.replace('_', '-')}"


def suite_task(task: str) -> tuple[str, str]:
    """The (domain, task) that dm_control loads for a "domain-task" name, in either spelling:
    finger-turn-hard is finger-turn_hard."""
    for domain, name in _suite().ALL_TASKS:
        if published_task(f"{domain}-{name}") == published_task(task):
            return domain, name
    raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(suite_tasks())}")


class Wrapper(dm_env.Environment):
    """Forwards everything to the wrapped environment; subclasses override what they change."""

    def __init__(self, env: dm_env.Environment):
        self._env = env

    def reset(self) -> dm_env.TimeStep:
        return self._env.reset()

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        return self._env.step(action)

    def observation_spec(self) -> Any:
        return self._env.observation_spec()

    def action_spec(self) -> specs.BoundedArray:
        return self._env.action_spec()

    def reward_spec(self) -> Any:
        return self._env.reward_spec()

    def discount_spec(self) -> Any:
        return self._env.discount_spec()

    def control_timestep(self) -> float:
        """Seconds of simulated time per step of this environment."""
        return self._env.control_timestep()

    def last_control_steps(self) -> int:
        """Control steps the last step() ran: fewer than the action repeat when the episode
        ended within it, 0 when it started a new episode."""
        return self._env.last_control_steps()

    def get_state(self) -> dict[str, Any]:
        return self._env.get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        self._env.set_state(state)

    @property
    def physics(self):
        return self._env.physics

    def close(self) -> None:
        self._env.close()


class SuiteSnapshot(Wrapper):
    """Makes a suite environment's whole state saveable as numpy arrays and JSON, bit-exactly.

    physics.get_state() alone is not enough: the solver warm start, the step counter and the task's
    random state decide the next observations too. Tasks may also change the model when an episode
    starts, so restoring replays that reset from the random state the episode started with.
    """

    def __init__(self, env):
        super().__init__(env)
        self._episode_start_random = env.task.random.get_state()
        self._control_steps = 0

    def reset(self) -> dm_env.TimeStep:
        self._episode_start_random = self._env.task.random.get_state()
        self._control_steps = 0
        return self._env.reset()

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        # dm_env: a step on a fresh environment or after LAST starts a new episode; through
        # reset() here, so that the snapshot knows the random state that episode started from.
        if self._env._reset_next_step:
            return self.reset()
        self._control_steps = 1
        return self._env.step(action)

    def last_control_steps(self) -> int:
        return self._control_steps

    def get_state(self) -> dict[str, Any]:
        import mujoco  # here: importing it reads MUJOCO_GL, which tools that only name tasks lack

        physics = self._env.physics
        # Everything mj_step reads: time, qpos, qvel, act, the solver's warm start, controls,
        # mocap, userdata.
        which = mujoco.mjtState.mjSTATE_INTEGRATION
        integration = np.empty(mujoco.mj_stateSize(physics.model.ptr, which), dtype=np.float64)
        mujoco.mj_getState(physics.model.ptr, physics.data.ptr, integration, which)
        return {
            "integration": integration,
            "random": mt19937_to_tree(self._env.task.random.get_state()),
            "episode_start_random": mt19937_to_tree(self._episode_start_random),
            "step_count": int(self._env._step_count),
            "reset_next_step": bool(self._env._reset_next_step),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        env = self._env
        env.task.random.set_state(mt19937_from_tree(state["episode_start_random"]))
        self.reset()
        import mujoco

        physics = env.physics
        which = mujoco.mjtState.mjSTATE_INTEGRATION
        integration = np.asarray(state["integration"], dtype=np.float64)
        expected = mujoco.mj_stateSize(physics.model.ptr, which)
        if integration.shape != (expected,):
            raise ValueError(
                f"environment state has {integration.size} values, this task needs {expected}: "
                "the checkpoint comes from another task or MuJoCo version")
        mujoco.mj_setState(physics.model.ptr, physics.data.ptr, integration, which)
        physics.forward()
        env.task.random.set_state(mt19937_from_tree(state["random"]))
        env._step_count = int(state["step_count"])
        env._reset_next_step = bool(state["reset_next_step"])


class RescaleAction(Wrapper):
    """The agent acts in [-1, 1]^A; this maps onto the task's bounds and clips."""

    def __init__(self, env):
        super().__init__(env)
        spec = env.action_spec()
        self._low = spec.minimum.astype(np.float64)
        self._high = spec.maximum.astype(np.float64)
        self._spec = specs.BoundedArray(spec.shape, np.float32, -1.0, 1.0, name="action")

    def action_spec(self) -> specs.BoundedArray:
        return self._spec

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        scaled = self._low + (action + 1.0) * 0.5 * (self._high - self._low)
        return self._env.step(np.clip(scaled, self._low, self._high))


class ActionRepeat(Wrapper):
    """Repeats each action; rewards are summed and discounts multiplied over the repeats."""

    def __init__(self, env, repeat: int):
        super().__init__(env)
        self._repeat = repeat
        self._control_steps = 0

    def control_timestep(self) -> float:
        return self._env.control_timestep() * self._repeat

    def reset(self) -> dm_env.TimeStep:
        self._control_steps = 0
        return self._env.reset()

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        time_step = self._env.step(action)
        self._control_steps = self._env.last_control_steps()
        if time_step.first():  # a new episode started; the action is not applied
            return time_step
        reward, discount = time_step.reward, time_step.discount
        while self._control_steps < self._repeat and not time_step.last():
            time_step = self._env.step(action)
            self._control_steps += self._env.last_control_steps()
            reward += time_step.reward * discount
            discount *= time_step.discount
        return time_step._replace(reward=reward, discount=discount)

    def last_control_steps(self) -> int:
        return self._control_steps


def spec_layout(observation_spec: dict[str, specs.Array]) -> dict[str, slice]:
    """Where each named observation sits in the vector that FlattenObservation makes."""
    layout, start = {}, 0
    for key, spec in observation_spec.items():
        layout[key] = slice(start, start + int(np.prod(spec.shape)))
        start = layout[key].stop
    return layout


class FlattenObservation(Wrapper):
    """Concatenates the observation dict, in spec order, into one float32 vector."""

    def __init__(self, env):
        super().__init__(env)
        size = max((s.stop for s in spec_layout(env.observation_spec()).values()), default=0)
        self._spec = specs.Array((size,), np.float32, name="observation")

    def observation_spec(self) -> specs.Array:
        return self._spec

    def _flatten(self, time_step: dm_env.TimeStep) -> dm_env.TimeStep:
        obs = np.concatenate([np.ravel(v) for v in time_step.observation.values()])
        return time_step._replace(observation=obs.astype(np.float32))

    def reset(self) -> dm_env.TimeStep:
        return self._flatten(self._env.reset())

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        return self._flatten(self._env.step(action))


def make_env(task: str, seed: int, action_repeat: int = 2) -> Wrapper:
    """A suite task named "domain-task" (suite_task's spellings), seeded through
    task_kwargs={"random": seed}."""
    domain, name = suite_task(task)
    env = _suite().load(domain, name, task_kwargs={"random": seed})
    return FlattenObservation(ActionRepeat(RescaleAction(SuiteSnapshot(env)), action_repeat))


def observation_layout(task: str) -> dict[str, slice]:
    """The task's named observations and where each sits in its runs' observation vectors."""
    domain, name = suite_task(task)
    return spec_layout(_suite().load(domain, name).observation_spec())


def observation_column(task: str, obs_dim: int, name: str) -> int:
    """Where the task's one-number observation `name` sits in a run's observation vectors, checked
    against the run's `obs_dim`."""
    layout = observation_layout(task)
    size = max(s.stop for s in layout.values())
    if size != obs_dim:
        raise ValueError(f"{task}'s observations make {size} numbers with this dm_control and "
                         f"{obs_dim} in the run; read it with the dm_control that wrote it")
    single = [key for key, s in layout.items() if s.stop - s.start == 1]
    if name not in single:
        raise ValueError(f"--observation must be one of {task}'s one-number observations "
                         f"({', '.join(single) or 'none'}), got {name!r}")
    return layout[name].start


def check_observation_size(env: Wrapper, task: str, obs_dim: int, where: str) -> None:
    """Refuses, in one line, an environment whose observations do not fit a checkpoint's
    networks (the task of another dm_control)."""
    size = env.observation_spec().shape[0]
    if size != obs_dim:
        raise ValueError(f"{where} expects {obs_dim} observations, {task} gives {size}")
