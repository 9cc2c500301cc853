"""GAC whose pi_E waits for reward: --config=configs/pi_e_after_reward.py:pendulum-swingup.

Until an update has trained the critics on a non-zero reward, GAC explores with samples of its own
policy, as SAC does; then pi_E takes over, with beta_t's epochs counted from there. On a dense task
the first update, which comes before the first exploring action, already trains on rewards, so this
is the paper's GAC action for action (under update_schedule=blocks the first block explores as
SAC); on a sparse one pi_E does not explore with critics that have never seen a reward. Off by
default (agent.pi_e_from="warmup").
"""

from gac_dmc.config import base_config


def get_config(task: str = "pendulum-swingup"):
    config = base_config(task)
    config.agent.pi_e_from = "reward"
    return config
