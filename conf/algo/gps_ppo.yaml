# @package _global_
# GPS-PPO (§4.1.3): GPS until the controllers converge (algo.converge_tol, Algorithm 1 line 10), then PPO on
# on-policy data only (no buffer), from the imitated network. PPO's keys are algo/ppo.yaml's.
defaults:
  - gps
  - _self_
algo:
  name: gps_ppo
  max_imitation_fraction: 0.5  # switch to PPO at the latest when the next iteration would pass half the budget
