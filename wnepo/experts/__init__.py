"""The trajectory experts that the guided methods imitate, and that run as methods of their own: the paper's
iLQG (:mod:`~wnepo.experts.ilqg`: linear-Gaussian controllers improved by KL-constrained LQR on fitted
dynamics, §3.2.1–3.2.2) and the MPC expert (:mod:`~wnepo.experts.mpc`: receding-horizon iLQG on the
simulator, with its episode cache in :mod:`~wnepo.experts.mpc_source`).
"""
