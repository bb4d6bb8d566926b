# @package _global_
# GPS by BADMM (§3.2, Eq. 8-9, 13-16, 23-25): `wnepo-train algo=gps`. The method is described in
# wnepo/algos/gps.py and wnepo/gps/trainer.py; measurements in benchmarks/RESULTS.md, "Guided policy search".
# Controllers, dynamics and the iLQG keys come from algo/ilqg.yaml (`control.dynamics=fitted|mujoco`), the
# policy network from algo/ppo.yaml's `algo.actor` and `algo.obs_norm` (gps and we_gps use no other PPO key;
# gps_ppo and wnepo do). The policy's training set: a FIFO buffer of as many transitions as `buffer` can hold.
defaults:
  - ppo@algo
  - ilqg
  - _self_
algo:
  name: gps
  max_imitation_fraction: null  # gps_ppo / wnepo: the imitation phase uses at most this share of the budget
  badmm:
    target_form: derived      # derived: mu_p - C lambda / nu (minimiser of Eq. 9's policy step) | cbfinn: mu_p - nu C lambda
    dual_rate: 0.1            # alpha of Eq. 9; cbfinn/gps 0.1 ("to match the matlab reference")
    dual_precondition: false  # true: cbfinn/gps's lambda step, preconditioned by C^-1; false: Eq. 9 as printed
    init_nu: 0.01             # nu_t at the start; cbfinn/gps default 0.01
    nu_schedule: adaptive     # adaptive: cbfinn/gps's MuJoCo rule (x2 / x0.5 by KL_t against its mean over t) | constant
    nu_increase: 2.0
    nu_decrease: 0.5
    nu_upper: 0.5             # x increase where KL_t >= mean + upper * std
    nu_lower: 1.0             # x decrease where KL_t < mean - lower * std
    min_nu: 1.0e-6
    max_nu: 100.0
    ent_reg: 0.0              # 2 ent_reg I added to Eq. 24's mean precision
    policy_epochs: 10         # passes over the buffer per policy step (Figure 5: close after about 9 epochs)
    policy_batch_size: 500    # paper's mini-batch
    policy_lr: 1.0e-3         # Adam, the regression (cbfinn/gps 1e-3)
    policy_weight_decay: 0.0
    imitation_weights: precision  # the regression's weights: precision (Eq. 25, C_t^-1) | clipped | uniform (plain
                                  # least squares); under Eq. 25 1 % of an MPC expert's steps carry most of the loss
                                  # (RESULTS.md, "Why the imitation does not fit"); Eq. 24's sigma uses C_t^-1 always
    precision_clip: 100.0         # clipped: eigenvalues capped at this multiple of the set's median eigenvalue
    policy_prior: true        # GMM prior for the policy's linearisation (reference §3.5)
    regularization: 1.0e-6    # ridge of the linearisation
    evaluate_policy: true     # one noise-free policy rollout per condition and iteration (logged, not training)
