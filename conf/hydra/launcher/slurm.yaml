# @package hydra.launcher
# `wnepo-train -m hydra/launcher=slurm ...`: every job of the sweep becomes one SLURM job through submitit
# (hydra-submitit-launcher; install with `pip install -e ".[slurm]"`). Run the command on a login node; the
# sweep directory must be on a filesystem that the compute nodes share. Override anything below on the command
# line, e.g. `hydra.launcher.partition=cpu hydra.launcher.timeout_min=1440`.
defaults:
  - submitit_slurm

timeout_min: 720      # wall-clock limit of one training job, minutes
cpus_per_task: 2
mem_gb: 8
partition: null       # the cluster's default partition
array_parallelism: 64 # at most this many of the sweep's jobs run at once
