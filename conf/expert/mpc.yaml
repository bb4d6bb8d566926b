# The MPC expert: `wnepo-train algo=ilqg expert=mpc` (wnepo/control/mpc.py, wnepo/experts/mpc.py, wnepo/algos/mpc_expert.py).
# Receding-horizon iLQG on the known MuJoCo model (planner_model below):
# every `replan_every` control steps, `iterations` iLQR iterations over `horizon` steps warm-started from the
# shifted plan; the executed laws (K_t, k_t, C_t = Q_uu^-1) are recorded per step. algo=ilqg then runs one MPC
# episode per condition and iteration (algo.num_conditions, algo.iterations; training episodes, recorded with
# source=controller) and evaluates the MPC expert itself under freshly drawn contact.
# Measurements and the compute per episode: benchmarks/RESULTS.md, "MPC expert (`expert=mpc`)".
# The guided methods (gps, we_gps, gps_ppo, wnepo) with expert=mpc imitate its recorded laws by Eq. 25 with
# lambda = 0 (wnepo/gps/expert_imitation.py); ppo and we_ppo use no expert and refuse it.
name: mpc
run_suffix: _mpc         # run folders are ALGO_mpc_ENV_sSEED, apart from the lqr expert's ALGO_ENV_sSEED
episodes_per_condition: null  # expert episodes per condition in a run (null: no limit): ilqg, gps, we_gps end
                              # training, wnepo and gps_ppo switch to PPO ("expert budget")
holdout_episodes: 0      # the guided methods: each condition's last this many of its episodes_per_condition are
                         # held out, never trained on (not in the buffer, not in the normaliser), and the policy's
                         # imitation RMSE on them is logged (iterations.csv holdout_rmse, results.json
                         # holdout_rmse_final); e.g. 1 of 5 holds out the last fifth. 0: none
eval_trials: null        # algo=ilqg's evaluation trials (each one an MPC episode); null: eval.trials
cache_dir: null          # a folder of computed expert episodes shared by runs (wnepo/experts/mpc_source.py): an
                         # episode depends on the env's state before it, this group and the code, never on the
                         # policy, so runs of one seed reuse each other's; null: no cache
horizon: 14              # H control steps (0.35 s, MJPC's humanoid) planned at each replan; 60 before the walking
                         # residuals (RESULTS.md, "The MPC expert with walking residuals")
iterations: 2            # iLQR iterations per replan (3 before the walking residuals)
replan_every: 1          # control steps executed between replans (1..horizon); 2 before the walking residuals
derivative_skip: 2       # finite differences at every k-th time point, linearly interpolated between (MJPC)
fd_eps: 1.0e-3           # finite-difference step of whole control steps (tangent state and action); 1e-5
                         # sees the contact's non-smooth map (RESULTS.md, known dynamics) and fell sooner
line_search: [1.0, 0.5, 0.25, 0.1, 0.03, 0.01]   # step sizes rolled out in parallel; the cheapest decrease wins
mu_init: 1.0e-3          # Tassa-2012 regularisation on V_xx: start, bounds, x10 on failure, /3 on success
mu_min: 1.0e-6
mu_max: 1.0e8
mu_increase: 10.0
mu_decrease: 3.0
mu_reset: true           # restart mu at mu_init at every replan (a mu stuck at its bound stalls every later replan)
threads: 2               # threads of the batched rollouts (mujoco.rollout and the line search)
planner_substeps: null   # physics steps per 25 ms control step in the planner; null: the env's (40)
planner_model: nominal   # nominal: the nominal contact, as evaluation must (a policy cannot see the evaluation
                         # env's physics) | episode: the episode's own model, drawn contact included (the
                         # simulator as known dynamics; the default before the experts issue)
action_noise: 0.0        # executed noise N(0, action_noise^2 C_t); 0 executes the mean
init:                    # PD stance law around each episode's first pose: the first plan and every plan's tail
  kp: 3.0                # N*m/rad
  kd: 0.1                # N*m*s/rad
shaping:                 # added to -r of Eq. 26 at every planned state; reported beside the plain reward
  posture: 20.0          # * |rotvec|^2                        (study run D: att 5; 20 with the walking residuals)
  angular_velocity: 0.01 # * |omega|^2                         (angvel 0.01)
  tilt_barrier: 1000.0   # * sum relu(|rotvec_i| - tilt_limit)^2 (att_bar 1000)
  tilt_limit: 0.25       # rad (the env falls at pi/4)
  height_barrier: 1000.0 # * relu(height_limit - (z - z0))^2   (z_bar 1000)
  height_limit: -0.03    # m (falls at z - z0 <= -0.11)
  speed_cap_weight: 5.0  # * relu(vx - speed_cap)^2            (w_vcap 5: against ballistic dives)
  speed_cap: 0.65        # m/s (0.4 before: 4 m in 10 s from rest needs more than 0.4 m/s)
walking:                 # MJPC-style residuals added to the cost (wnepo/control/walking_cost.py); 0 switches a term off.
                         # The weights: a screen of 2 episodes per setting (RESULTS.md, "The MPC expert with walking residuals")
  height: 1000.0         # * (c_z - f_z - h*)^2: the CoM's height above the feet's midpoint
  height_target: null    # h*, m; null: the nominal crouch's
  balance: 500.0         # * |c_xy + t_c * cdot_xy - f_xy|^2: the capture point over the feet's midpoint; 300 before
                         # the experts issue's 40-episode check (500: 0 falls in 40, 300: 9; RESULTS.md)
  capture_time: null     # t_c, s; null: sqrt(h*/g)
  pelvis_feet: 1000.0    # * |p_xy - f_xy|^2: the torso over the feet
  speed: 25.0            # * (cdot_x - speed_target)^2
  speed_target: 0.55     # m/s
  posture: 0.0           # * |q_hinges - q*_hinges|^2 (q*: the nominal crouch)
  action_change: 0.5     # * |u_t - u_{t-1}|^2 over the plan (u_{-1}: the last executed action)
