"""GAC's exploration on a modern critic: --config=configs/gac_plus.py:walker-run (any suite task).

The critic recipe of BRO (Nauman et al., 2024) and SimBa (Lee et al., 2025) at their 100k-step
DMC settings, switch by switch, on top of the SimBa repository's SAC settings (which alone lift GAC
on cheetah-run, BENCHMARKS.md); every switch is also a field of configs/base.py, off there. Not all
of SimBa's own recipe: it also uses one critic, AdamW at 1e-4 with weight decay 1e-2, a 128-wide
actor, initial temperature 0.01, target entropy -|A|/2 and no resets (all fields here; README gives
them as overrides, on our BRO-style blocks).
Its plain-exploration ablation is the same file with --config.agent.name=sac.
"""

from gac_dmc.config import base_config, simba_sac_settings


def get_config(task: str = "walker-walk"):
    c = simba_sac_settings(base_config(task))
    a = c.agent
    a.critic_blocks, a.critic_width = 2, 512  # BRO's and SimBa's critic: 2 residual blocks of 512
    a.actor_blocks, a.actor_width = 1, 256  # BRO's actor
    a.normalize_obs = True  # SimBa's running observation statistics
    a.target_pessimism = 0.5  # halfway between clipped double Q and the mean: less pessimistic
    # 1-step returns, as BRO and SimBa: uncorrected 3-step returns (this file until they were
    # measured) cost GAC half its walker-run score, a fifth of its cheetah-run one and 2% of its
    # walker-walk one (one seed, BENCHMARKS.md).
    a.n_step = 1
    # SimBa's replay ratio: 2 updates per agent step (configs/base.yaml there) at its action repeat
    # of 2 (configs/env/dmc_*.yaml there), the base config's 1 per env step.
    c.updates_per_env_step = 1.0
    # One reset in a 100k run. BRO's 2-updates-per-step runs (the anchor) reset once, at 15k agent
    # steps, its 10-per-step runs at 15k and 50k (reset_list in jaxrl/bro/bro_learner.py there).
    # Kept because every bar was measured with it, though reset_interval=0 scored GAC 76.9 higher on
    # cheetah-run (3 seeds) and level on walker-run (1 seed); SAC and walker-walk without it are
    # unmeasured.
    c.reset_interval = 50_000
    return c
