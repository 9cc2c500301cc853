"""The SimBa repository's SAC settings where they differ from the GAC authors' (rlkit) code:
--config=configs/simba_settings.py:cheetah-run, with --config.agent.name=sac or gac.

Read from SonyResearch/simba (run.py, configs/agent/sac.yaml, scale_rl/networks/*.py,
scale_rl/agents/sac/*.py): the source of the SAC anchor in ../shared/anchors/dmc_returns.csv.
Everything else (2x256 MLPs, Adam 3e-4, batch 256, gamma 0.99, tau 0.005, initial temperature 1,
target entropy -|A|, clipped double Q, 10k env steps of warm-up, one update per env step) is the
same in both and in configs/base.py.
"""

from gac_dmc.config import base_config


def get_config(task: str = "walker-walk"):
    c = base_config(task)
    a = c.agent
    a.warmup_actions = "uniform"  # run.py: action_space.sample() until the buffer can sample
    a.init = "orthogonal"  # networks/layers.py MLPBlock: orthogonal(sqrt 2); heads orthogonal(1)
    a.log_std_squash, a.log_std_min, a.log_std_max = "tanh", -10.0, 2.0  # networks/policies.py
    a.update_order = "actor_first"  # agents/sac/sac_agent.py _update_sac_networks
    a.temperature_loss = "alpha"  # agents/sac/sac_update.py update_temperature
    return c
