"""GAC's exploration on a modern critic: --config=configs/gac_plus.py:walker-run (any suite task).

The critic recipe of BRO (Nauman et al., 2024) and SimBa (Lee et al., 2025) at their 100k-step
DMC settings, switch by switch, on top of the SimBa repository's SAC settings
(gac_dmc.config.simba_sac_settings); every switch is also a field of configs/base.py, off there.
Its plain-exploration ablation is the same file with --config.agent.name=sac. Results:
BENCHMARKS.md, "Modern critic".

Not all of SimBa's own recipe (SonyResearch/simba configs/agent/sac_simba.yaml): it also uses one
critic, AdamW at 1e-4 with weight decay 1e-2, a 128-wide actor, initial temperature 0.01, target
entropy -|A|/2 and no resets. These are fields too; on our BRO-style blocks (SimBa's own block is
x + MLP(LN(x)) with a final LayerNorm), with GAC's exploration, for cheetah-run (6 actuators):

  python -m gac_dmc.train --config=configs/gac_plus.py:cheetah-run \
      --config.agent.num_critics=1 --config.agent.actor_width=128 --config.agent.weight_decay=0.01 \
      --config.agent.actor_lr=1e-4 --config.agent.critic_lr=1e-4 --config.agent.alpha_lr=1e-4 \
      --config.agent.init_alpha=0.01 --config.agent.target_entropy=-3 --config.reset_interval=0
"""

from gac_dmc.config import base_config, simba_sac_settings


def get_config(task: str = "walker-walk"):
    c = simba_sac_settings(base_config(task))
    a = c.agent
    a.critic_blocks, a.critic_width = 2, 512  # BRO's and SimBa's critic: 2 residual blocks of 512
    a.actor_blocks, a.actor_width = 1, 256  # BRO's actor
    a.normalize_obs = True  # SimBa's running observation statistics
    a.target_pessimism = 0.5  # halfway between clipped double Q and the mean: less pessimistic
    # 1-step returns, as BRO and SimBa (the 3-step returns this file once used: BENCHMARKS.md).
    a.n_step = 1
    # SimBa's replay ratio: 2 updates per agent step (configs/base.yaml there) at its action repeat
    # of 2 (configs/env/dmc_*.yaml there), the base config's 1 per env step.
    c.updates_per_env_step = 1.0
    # One reset in a 100k run. BRO's 2-updates-per-step runs (the anchor) reset once, at 15k agent
    # steps, its 10-per-step runs at 15k and 50k (reset_list in jaxrl/bro/bro_learner.py there).
    # reset_interval=0 turns it off (SimBa's schedule); BENCHMARKS.md, "No reset against one at
    # 50k", has what each does and why the reset is kept.
    c.reset_interval = 50_000
    return c
