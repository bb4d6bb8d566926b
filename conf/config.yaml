# wnepo's Hydra configuration: `wnepo-train` with no arguments runs these defaults.
# Override anything on the command line, e.g. `wnepo-train env=walker_walk algo=random seed=3 budget.episodes=5`.
defaults:
  - env: biped
  - algo: wnepo
  - buffer: weighted
  - logger: csv
  - override hydra/launcher: local   # multirun (-m) runs jobs in parallel; also: ray, slurm
  - _self_

seed: 0
device: cpu

budget:               # the default is a short WNEPO run (a few minutes on 2 cores); the paper: episodes=5000
  episodes: 5000      # training episodes: every interaction with the simulator, controller rollouts included
  env_steps: 50000    # cap on training env steps (null: none); training stops at whichever budget runs out first

eval:
  trials: 30          # §4.2.2: 30 trials of the deterministic policy, each with freshly drawn contact parameters
  seed_offset: 100000 # evaluation envs are seeded with seed + seed_offset, apart from every training env

collector:
  backend: local      # local (TorchRL's in-process Collector); later: process, ray
  num_workers: 1
  frames_per_batch: 400

deterministic: false
resume: false
progress: true        # progress bar on stderr
video: true           # render one evaluation walk into the run directory where GL is available

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${algo.name}_${env.name}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${algo.name}_${env.name}_s${seed}
  job:
    chdir: false
