# The default expert of algo=ilqg (and of the guided methods): time-varying linear-Gaussian controllers improved
# by KL-constrained LQR iterations on fitted or known dynamics (conf/algo/ilqg.yaml, wnepo/algos/ilqg.py).
# `expert=mpc` selects the receding-horizon iLQG expert instead (conf/expert/mpc.yaml): algo=ilqg runs it, the
# guided methods imitate it; ppo and we_ppo use no expert and refuse expert=mpc.
name: lqr
run_suffix: ""          # added to run folder names after the algo (mpc: "_mpc"), so a sweep over experts keeps both
