# @package hydra.launcher
# The default launcher of `wnepo-train -m ...`: joblib runs the sweep's jobs as parallel local processes.
# One job per core by default (n_jobs: -1); choose another number with `hydra.launcher.n_jobs=4`.
# joblib's process backend limits each worker's BLAS/OpenMP threads to cores / n_jobs, so torch does not
# oversubscribe the machine.
defaults:
  - joblib

n_jobs: -1
