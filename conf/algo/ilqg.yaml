# @package _global_
# iLQG (§3.2.1-3.2.2, Algorithm 1 lines 3-10, Figure 4): `wnepo-train algo=ilqg [control.dynamics=mujoco]`.
# Trajectory-centric: one time-varying linear-Gaussian controller, one dynamics fit and one GMM prior per fixed
# initial condition. The method, the cost (l = -r of Eq. 26 on T+1 time points) and the fall rule are described
# in wnepo/algos/ilqg.py and wnepo/experts/ilqg.py; measurements in benchmarks/RESULTS.md, "iLQG on the biped".
# This file is global-packaged so that the dynamics switch is `control.dynamics`, as the issue names it.
algo:
  name: ilqg
  num_conditions: 4           # fixed initial states (make_env(condition=i)); cbfinn/gps examples: 4
  samples_per_condition: 5    # M rollouts per condition and iteration; cbfinn/gps: 5 (needs the GMM prior)
  iterations: null            # K; null: iterate until the budget (budget.episodes) is spent
  inner_updates: 1            # J KL-constrained LQR updates per dynamics fit; cbfinn/gps trajectory optimisation: 1
  kl_step: 0.2                # KL target per time point; the step's target is kl_step * step_mult * (T+1); cbfinn 0.2
  min_step_mult: 0.01         # bounds of the adapted multiplier (reference §2.7); cbfinn defaults
  max_step_mult: 10.0
  step_rule: laplace          # realised improvement for the step rule: laplace (cbfinn: new controller under the new fit) | mc (mean sample cost change)
  min_eta: 1.0e-8             # bracket of the eta search; cbfinn defaults
  max_eta: 1.0e16
  converge_tol: 0.5           # alpha of Algorithm 1 line 10: |E_p[l] - E_p^[l]| <= alpha (cost units: about 1/50 of standing's -25)
  stop_when_converged: false  # ilqg, gps, we_gps: end training at the first iteration whose every condition meets converge_tol
  min_alive_samples: 2        # steps with fewer live samples (after falls) get the fallen-state-held dynamics
  regularization: 1.0e-6      # ridge on cov(z,z) of the fit (raised x100 up to twice if the fit fails); cbfinn
  deterministic_rollouts: true  # one extra noise-free rollout per condition and iteration (logged, not a training episode)
  torch_threads: 1            # torch.set_num_threads: the LQR's small LAPACK calls are ~10x faster on one thread
  prior:                      # GMM dynamics prior (reference §1.4); cbfinn's MuJoCo examples
    max_clusters: 20
    min_samples_per_cluster: 40
    max_samples: 20           # trajectories pooled (the last 4 iterations at M = 5)
    strength: 1.0             # pseudo-samples m = n0
    max_iterations: 5         # EM iterations per update, warm-started from the last mixture (cbfinn: 100). 5 takes the
                              # fit from ~50 % of an iteration to under 20 % with the same controllers over 8
                              # iterations (benchmarks/RESULTS.md, "iLQG iteration wall-time split"); results
                              # recorded before this default say algo.prior.max_iterations=100
  init:                       # PD stance controller around each condition's initial pose (the feasibility study's)
    kp: 3.0                   # N*m/rad (1 normalised action unit per rad at the biped's gear 3)
    kd: 0.1                   # N*m*s/rad
    std: 0.1                  # exploration std in normalised action units (0.3 N*m); study: 0/5 falls at 0.1
  shaping:                    # terms added to -r at t >= 1 (0 = off); reported beside the plain reward
    posture: 0.0              # * |rotvec|^2
    angular_velocity: 0.0     # * |omega|^2
    tilt_barrier: 0.0         # * sum relu(|rotvec_i| - tilt_limit)^2
    tilt_limit: 0.4           # rad (falls at pi/4)
    height_barrier: 0.0       # * relu(height_limit - (z - z0))^2
    height_limit: -0.05       # m (falls at z - z0 <= -0.11)
    speed_cap_weight: 0.0     # * relu(vx - speed_cap)^2
    speed_cap: 0.4            # m/s
control:
  dynamics: fitted            # fitted (the paper's, §3.2.1) | mujoco (known model, nominal contact, linearised)
  fd_eps: 1.0e-5              # finite-difference step of the whole-control-step linearisation (mujoco)
  fd_centered: false          # central differences (2x the rollouts)
  fd_threads: 1               # mujoco.rollout threads
  noise_floor: 1.0e-6         # diagonal added to the known dynamics' residual covariance
