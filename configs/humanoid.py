"""Humanoid tasks: --config=configs/humanoid.py (walk) or configs/humanoid.py:run (stand, walk, run).

Humanoid is the one domain where the paper's gains were clear; it needs millions of steps.
"""

from gac_dmc.config import base_config


def get_config(task: str = "walk"):
    config = base_config(f"humanoid-{task}")
    config.num_env_steps = 2_000_000
    return config
