"""The evaluator's episode: one deterministic episode of a policy, with Ctrl-C held to env-step
boundaries. Flag-free, so tests and tools score a policy exactly as the evaluator does."""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Iterator

import numpy as np

from gac_dmc.kill_points import kill_at

if TYPE_CHECKING:
    from gac_dmc.agents.base import ActorCritic
    from gac_dmc.envs import Wrapper
    from gac_dmc.video import Mp4Writer


class CtrlC:
    """Ctrl-C while an episode is scored takes effect at its next env step, never inside a GL
    call or half-way through opening its video, so the unfinished video is removed and the GL
    context freed; anywhere else, at once (once `handle` is SIGINT's handler)."""

    deferring = False
    pending = False

    @classmethod
    def handle(cls, signum: int, frame: object) -> None:
        """SIGINT's handler: raises now, or marks the Ctrl-C for the next check."""
        if not cls.deferring:
            raise KeyboardInterrupt
        cls.pending = True

    @classmethod
    def check(cls) -> None:
        """Raises the Ctrl-C that came while deferred: at an env-step boundary."""
        if cls.pending:
            raise KeyboardInterrupt

    @classmethod
    @contextlib.contextmanager
    def deferred(cls) -> Iterator[None]:
        """Holds Ctrl-C back inside the block, then acts on one that came."""
        cls.deferring = True
        try:
            yield
        finally:
            cls.deferring = False
        cls.check()


def run_episode(env: Wrapper, agent: ActorCritic, video: Mp4Writer | None = None,
                camera_id: int = 0, height: int = 0, width: int = 0,
                step: int = 0) -> tuple[float, int]:
    """One deterministic episode; returns (return, env steps) and feeds frames to `video`.
    `step`, the checkpoint's, names the episode's kill points (WORKSPACE.md's test hook)."""
    from gac_dmc.video import render_frame

    time_step = env.reset()
    total, steps = 0.0, 0
    if video is not None:
        video.add(render_frame(env.physics, height, width, camera_id))
    while not time_step.last():
        CtrlC.check()
        action, _ = agent.act(time_step.observation, "eval")
        if not np.isfinite(action).all():  # MuJoCo would stop with a PhysicsError
            raise ValueError(f"its action became {action[~np.isfinite(action)][0]} at env step "
                             f"{steps} of an episode")
        time_step = env.step(action)
        total += float(time_step.reward)
        steps += env.last_control_steps()
        if video is not None:
            video.add(render_frame(env.physics, height, width, camera_id))
        kill_at("eval", step, steps)
    return total, steps
