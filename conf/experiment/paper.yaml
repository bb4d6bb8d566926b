# @package _global_
# The paper's settings (§4.1.2, §4.2.2) for the seven-method comparison of Table 3:
#   wnepo-train -m +experiment=paper algo=ilqg,gps,we_gps,ppo,we_ppo,wnepo,gps_ppo seed=0,1,2
#   wnepo-report multirun/DATE/TIME
# Buffer and evaluation: weighted buffer of 600 trajectories, alpha = (0.4, 0.5, 0.1), 30 evaluation trials.
# Networks: mini-batch 500, Adam 1e-4 (policy) and 2e-3 (critic), two hidden layers (300, 400) (conf/algo/ppo.yaml).
# Budget: 5000 episodes, no cap on env steps. A reduced run adds e.g. `budget.env_steps=48000` (the README's
# comparison says which budget produced its figures). The iLQG-only method ignores the network keys.
budget:
  episodes: 5000
  env_steps: null
buffer:
  capacity: 600
  alpha: [0.4, 0.5, 0.1]
algo:
  mini_batch_size: 500
  lr_actor: 1.0e-4
  lr_critic: 2.0e-3
eval:
  trials: 30
video: false
