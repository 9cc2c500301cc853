"""Chooses MuJoCo's OpenGL backend; must run before anything imports dm_control."""

from __future__ import annotations

import os
import shutil
import warnings


# The values dm_control accepts (dm_control/_render/__init__.py).
KNOWN_BACKENDS = ("egl", "osmesa", "glfw", "disable", "disabled", "off", "false", "0")


class GLConfigError(ValueError):
    """MUJOCO_GL names no backend dm_control knows."""


def nvidia_gpu_visible() -> bool:
    """Whether an NVIDIA GPU (and so hardware EGL) is visible to this process."""
    return shutil.which("nvidia-smi") is not None or os.path.exists("/dev/nvidia0")


def select_mujoco_gl() -> str:
    """Respect the user's MUJOCO_GL; otherwise egl when an NVIDIA GPU is visible, osmesa when not."""
    value = os.environ.get("MUJOCO_GL", "")
    if value and value.lower() not in KNOWN_BACKENDS:
        raise GLConfigError(f"MUJOCO_GL={value!r} is not a MuJoCo rendering backend; use osmesa "
                            "(CPU), egl (GPU or Mesa) or glfw (a display), or unset it")
    if not value:
        os.environ["MUJOCO_GL"] = "egl" if nvidia_gpu_visible() else "osmesa"
    # glfw warns on import and on each failed window; a failed render is reported by gac_dmc.video.
    warnings.filterwarnings("ignore", module="glfw")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    return os.environ["MUJOCO_GL"]
