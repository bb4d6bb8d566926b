# @package _global_
# A budget under which any of the seven methods finishes in well under a minute:
# `wnepo-train +experiment=smoke algo=...`. Episodes are cut to 0.5 s (20 control steps), so that one
# iteration of the trajectory methods (4 conditions x 5 rollouts) costs 400 steps; 60 episodes hold three of
# them, or one imitation iteration and a PPO update for gps_ppo and wnepo (PPO: mini-batches of 500 steps).
# Training stops at whichever budget runs out first.
budget:
  episodes: 60
  env_steps: 3000
env:
  options:
    time_limit: 0.5
eval:
  trials: 3
video: false
