env:
  name: biped_mathworks
  options:
    time_limit: 10.0
    contact_noise: 0.1
    normalized_z_reward: false
    joint_damping: 1.0
    physics_timestep: 0.000625
algo:
  name: wnepo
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
  time_limit_s: 3000
  num_conditions: 4
  samples_per_condition: 5
  iterations: null
  inner_updates: 1
  kl_step: 0.2
  min_step_mult: 0.01
  max_step_mult: 10.0
  step_rule: laplace
  min_eta: 1.0e-08
  max_eta: 1.0e+16
  converge_tol: 0.5
  stop_when_converged: false
  min_alive_samples: 2
  regularization: 1.0e-06
  deterministic_rollouts: true
  prior:
    max_clusters: 20
    min_samples_per_cluster: 40
    max_samples: 20
    strength: 1.0
    max_iterations: 5
  init:
    kp: 3.0
    kd: 0.1
    std: 0.1
  shaping:
    posture: 0.0
    angular_velocity: 0.0
    tilt_barrier: 0.0
    tilt_limit: 0.4
    height_barrier: 0.0
    height_limit: -0.05
    speed_cap_weight: 0.0
    speed_cap: 0.4
  max_imitation_fraction: 0.3
  badmm:
    target_form: derived
    dual_rate: 0.1
    dual_precondition: false
    init_nu: 0.01
    nu_schedule: adaptive
    nu_increase: 2.0
    nu_decrease: 0.5
    nu_upper: 0.5
    nu_lower: 1.0
    min_nu: 1.0e-06
    max_nu: 100.0
    ent_reg: 0.0
    policy_epochs: 10
    policy_batch_size: 500
    policy_lr: 0.001
    policy_weight_decay: 0.0
    imitation_weights: precision
    precision_clip: 100.0
    policy_prior: true
    regularization: 1.0e-06
    evaluate_policy: true
  importance_weights: truncated
  on_policy_fraction: 0.0
  max_importance_ratio: 1.0
  checkpoint_buffer: false
  switch_tol: 0.5
  switch_std: 0.6
  practice:
    critic_warmup_steps: 0
    controller_every: 4
control:
  dynamics: fitted
  fd_eps: 1.0e-05
  fd_centered: false
  fd_threads: 1
  noise_floor: 1.0e-06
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
seed: 0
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
progress: false
video: false
