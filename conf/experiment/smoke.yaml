# @package _global_
# A budget under which any method finishes in about a minute: `wnepo-train +experiment=smoke algo=...`.
# Training stops at whichever budget runs out first; 2000 env steps hold at least one update of every
# network method at its default settings (PPO / WE-PPO: mini-batches of 500 transitions).
budget:
  episodes: 40
  env_steps: 2000
eval:
  trials: 3
video: false
