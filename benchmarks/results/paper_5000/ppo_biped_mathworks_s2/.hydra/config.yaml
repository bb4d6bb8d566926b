env:
  name: biped_mathworks
  options:
    time_limit: 10.0
    contact_noise: 0.1
    normalized_z_reward: false
    joint_damping: 1.0
    physics_timestep: 0.000625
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
  lr_actor: 0.0001
  lr_critic: 0.002
  adam_eps: 1.0e-05
  anneal_lr: false
  max_grad_norm: 0.5
  clip_epsilon: 0.2
  gamma: 0.998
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
  gamma: null
  sampler: slice
  slice_len: 50
logger:
  backend: csv
expert:
  name: lqr
  run_suffix: ''
seed: 2
device: cpu
budget:
  episodes: 5000
  env_steps: null
eval:
  trials: 30
  seed_offset: 100000
collector:
  backend: local
  num_workers: 1
  frames_per_batch: 400
  fast: true
  ray:
    init:
      address: null
    num_cpus: 1
    num_gpus: 0
checkpoint:
  every: 10
  keep: 2
deterministic: false
resume: false
faults:
  max_consecutive: 10
debug:
  sigkill_at_episode: null
progress: true
video: false
