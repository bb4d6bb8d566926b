# The default expert of algo=ilqg (and of the guided methods): time-varying linear-Gaussian controllers improved
# by KL-constrained LQR iterations on fitted or known dynamics (conf/algo/ilqg.yaml, wnepo/algos/ilqg.py).
# `expert=mpc` selects the receding-horizon iLQG expert instead, for algo=ilqg only (the guided methods cannot
# imitate MPC episodes yet; any other algo with expert=mpc is refused).
name: lqr
