# @package _global_
# WNEPO (Algorithm 1): imitation phase (BADMM, the controllers filling the weighted buffer D) until
# |E_p[l] - E_p^[l]| <= algo.switch_tol, then the practice phase: PPO on sequences from D, which holds the
# controllers' and the policy's trajectories. See wnepo/algos/wnepo.py. PPO and WE-PPO keys: algo/ppo.yaml,
# algo/we_ppo.yaml; BADMM and iLQG keys: algo/gps.yaml, algo/ilqg.yaml.
defaults:
  - gps
  - we_ppo@algo
  - _self_
algo:
  name: wnepo
  switch_tol: 0.5              # alpha of Algorithm 1 line 10, mean over conditions of |E_p[l] - E_p^[l]| (cost units)
  max_imitation_fraction: 0.5  # the imitation phase ends at the latest when the next iteration would pass half the budget
  switch_std: null             # sigma of the policy when PPO begins: null keeps the imitated Sigma^pi of Eq. 24
                               # (about 0.09 from the paper's iLQG, 0.02 from the MPC expert); a number sets it
                               # in every action dimension (PPO alone starts at algo.actor.init_std = 0.6)
  importance_weights: truncated  # controller steps in D were drawn from p(u|x): capped ratio pi/mu (we_ppo.yaml)
  max_importance_ratio: 1.0
  practice:
    critic_warmup_steps: 0       # critic-only steps on sequences of D at the switch, before the first PPO update
    controller_every: 4        # a BADMM controller iteration (M rollouts per condition into D, fit, LQR, lambda) every N PPO updates; 0: none
