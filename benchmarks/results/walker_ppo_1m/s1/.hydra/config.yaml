env:
  name: walker-walk
  options:
    time_limit: 25.0
algo:
  name: ppo
  actor:
    hidden_sizes:
    - 300
    - 400
    activation: tanh
    init_std: 0.6
    min_std: 0.0001
    max_std: 5.0
  critic:
    hidden_sizes:
    - 300
    - 400
    activation: tanh
  lr_actor: 0.0003
  lr_critic: 0.002
  adam_eps: 1.0e-05
  anneal_lr: false
  max_grad_norm: 0.5
  clip_epsilon: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  epochs: 10
  mini_batch_size: 500
  episodes_per_iteration: 1
  steps_per_iteration: 4096
  normalize_advantage: true
  entropy_coeff: 0.0
  critic_loss: l2
  reward_scale: 1.0
  obs_norm:
    enabled: true
    clip: 10.0
  torch_threads: 1
  time_limit_s: null
buffer:
  kind: weighted
  capacity: 600
  max_transitions: null
  alpha:
  - 0.4
  - 0.5
  - 0.1
  gamma: 0.99
  sampler: slice
  slice_len: 50
logger:
  backend: csv
seed: 1
device: cpu
budget:
  episodes: 1000000
  env_steps: 1000000
eval:
  trials: 30
  seed_offset: 100000
collector:
  backend: local
  num_workers: 1
  frames_per_batch: 400
deterministic: false
resume: false
progress: false
video: false
