"""Offscreen frames at the model's render quality and at the CPU-cheap one; whole mp4 files."""

import os

import numpy as np

from gac_dmc.envs import make_env
from gac_dmc.video import Mp4Writer, mp4_is_whole, render_frame, set_render_quality


def _frames(samples, shadow_size, steps=40):
    env = make_env("walker-walk", 0, 2)
    try:
        set_render_quality(env.physics, samples, shadow_size)
        env.reset()
        frames = [render_frame(env.physics, 48, 64, 0)]
        action = np.full(env.action_spec().shape, 0.5, np.float32)
        for _ in range(steps):
            env.step(action)
            frames.append(render_frame(env.physics, 48, 64, 0))
        return frames
    finally:
        env.physics.free()


def test_cheap_quality_draws_the_same_scene_without_anti_aliasing():
    default, cheap = _frames(None, None), _frames(0, 512)
    assert default[0].shape == (48, 64, 3) and default[0].dtype == np.uint8
    differences = [np.abs(a.astype(float) - b).mean() for a, b in zip(default, cheap)]
    assert 0 < max(differences) < 20 and np.mean(differences) < 8
    assert np.abs(default[-1].astype(float) - default[0]).mean() > 0.5  # the walker moved


def test_only_a_whole_mp4_counts_as_whole(tmp_path):
    path = str(tmp_path / "videos" / "0.mp4")
    video = Mp4Writer(path, fps=30)
    for i in range(20):
        video.add(np.full((16, 16, 3), 10 * i, np.uint8))
    video.close()
    assert mp4_is_whole(path) and os.listdir(tmp_path / "videos") == ["0.mp4"]
    data = open(path, "rb").read()
    for name, content in (("cut.mp4", data[:len(data) // 2]), ("short.mp4", data[:-1]),
                          ("junk.mp4", b"\0" * 64), ("empty.mp4", b"")):
        (tmp_path / name).write_bytes(content)
        assert not mp4_is_whole(str(tmp_path / name)), name
