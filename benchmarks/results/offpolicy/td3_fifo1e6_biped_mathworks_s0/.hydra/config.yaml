env:
  name: biped_mathworks
  options:
    time_limit: 10.0
    contact_noise: 0.1
    normalized_z_reward: false
    joint_damping: 1.0
    physics_timestep: 0.000625
algo:
  name: td3
  buffer_suffix: _${buffer.kind}
  hidden_sizes:
  - 400
  - 300
  gamma: 0.99
  tau: 0.005
  actor_lr: 0.001
  critic_lr: 0.001
  weight_decay_actor: 1.0e-05
  weight_decay_critic: 0.0002
  max_grad_norm: 1.0
  grad_clip: per_parameter
  batch_size: 256
  policy_delay: 2
  policy_noise: 0.2
  noise_clip: 0.5
  exploration:
    theta: 1.0
    mu: 0.0
    sigma: 0.1
  buffer_transitions: 1000000
  updates_per_step: 1.0
  warmup_steps: 256
  frames_per_batch: 400
  checkpoint_buffer: false
  torch_threads: 1
  time_limit_s: 6000
buffer:
  kind: fifo
  capacity_transitions: 240000
  sampler: slice
  slice_len: 50
logger:
  backend: csv
expert:
  name: lqr
  run_suffix: ''
seed: 0
device: cpu
budget:
  episodes: 2000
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
video: true
