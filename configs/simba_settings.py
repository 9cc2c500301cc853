"""The SimBa repository's SAC settings where they differ from the GAC authors' (rlkit) code:
--config=configs/simba_settings.py:cheetah-run, with --config.agent.name=sac or gac.

The five switches and their sources are in gac_dmc.config.simba_sac_settings. Everything else
(2x256 MLPs, Adam 3e-4, batch 256, gamma 0.99, tau 0.005, initial temperature 1, target entropy
-|A|, clipped double Q, 10k env steps of warm-up, one update per env step) is the same in both and
in configs/base.py.
"""

from gac_dmc.config import base_config, simba_sac_settings


def get_config(task: str = "walker-walk"):
    return simba_sac_settings(base_config(task))
