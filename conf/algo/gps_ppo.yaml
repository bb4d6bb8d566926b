# @package _global_
# GPS-PPO (§4.1.3): GPS until the controllers converge (algo.converge_tol, Algorithm 1 line 10), then PPO on
# on-policy data only (no buffer), from the imitated network. PPO's keys are algo/ppo.yaml's.
defaults:
  - gps
  - _self_
algo:
  name: gps_ppo
  max_imitation_fraction: 0.5  # switch to PPO at the latest when the next iteration would pass half the budget
  switch_std: null             # sigma of the policy when PPO begins: null keeps the imitated Sigma^pi of Eq. 24
                               # (about 0.09 from the paper's iLQG, 0.02 from the MPC expert); a number sets it
                               # in every action dimension (PPO alone starts at algo.actor.init_std = 0.6)
