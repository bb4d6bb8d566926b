# The default expert of algo=ilqg (and of the guided methods): time-varying linear-Gaussian controllers improved
# by KL-constrained LQR iterations on fitted or known dynamics (conf/algo/ilqg.yaml, wnepo/algos/ilqg.py).
# Other algos ignore this group. `expert=mpc` selects the receding-horizon iLQG expert instead.
name: lqr
