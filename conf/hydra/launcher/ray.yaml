# @package hydra.launcher
# `wnepo-train -m hydra/launcher=ray ...`: every job of the sweep becomes one Ray task (hydra-ray-launcher;
# install with `pip install -e ".[ray]"`).
#
# Which Ray: with `address: null` ray.init() attaches to the cluster named by the RAY_ADDRESS environment
# variable, else to a cluster already started on this machine (`ray start --head`), else it starts a local
# Ray instance for the sweep. Name one explicitly with `hydra.launcher.ray.init.address=HOST:6379`.
# On a cluster, every node needs wnepo installed and `hydra.sweep.dir` must be on a shared filesystem.
# Written out rather than extending the plugin's own `ray` config: a file of the same name cannot name it in
# its defaults list.
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:
    address: null
    # hydra-ray-launcher passes a default object-store size to ray.init(), which Ray refuses when attaching
    # to an existing cluster; null lets Ray size it (local instance) or keep the cluster's (attached).
    object_store_memory: null
  remote:
    num_cpus: 1   # CPUs Ray reserves for one training job; Ray runs as many jobs at once as fit the cluster
