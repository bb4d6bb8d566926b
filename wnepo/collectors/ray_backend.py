"""``collector.backend=ray``: TorchRL's ``RayCollector`` with :class:`~wnepo.collectors.FastCollector` actors.

Each of the W Ray actors holds one env and a copy of the policy and returns F/W steps per batch; the batches
are stacked into ``[W, F/W]`` (``[F]`` when W = 1), the same data as the ``local`` and ``process`` backends
give for a seed (trajectory ids and noise as in :mod:`wnepo.collectors.fast`). The actors ask Ray for
``collector.ray.num_cpus`` CPUs and ``collector.ray.num_gpus`` GPUs each (0 unless the config says so), and
``ray.init`` receives ``collector.ray.init`` (``address: null`` attaches to ``RAY_ADDRESS`` or a running
cluster, else starts a local instance). Needs the ``ray`` extra (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from tensordict import TensorDict, TensorDictBase


def make_ray_collector(create_env_fn: Callable, policy: Any, *, num_workers: int, frames_per_batch: int,
                       init: dict | None = None, num_cpus: float = 1, num_gpus: float = 0,
                       memory: int | None = None):
    """A ``RayCollector`` (synchronous, ``num_workers`` remote :class:`~wnepo.collectors.FastCollector`).

    Args:
        create_env_fn: a picklable env constructor.
        policy: the policy module (its weights are sent at :meth:`update_policy_weights_`).
        num_workers: W actors, one env each.
        frames_per_batch: F over all actors (a multiple of W).
        init: ``ray.init`` keyword arguments (merged over TorchRL's defaults).
        num_cpus: CPUs per actor.
        num_gpus: GPUs per actor (0: none).
        memory: bytes of memory Ray reserves per actor (None: no reservation).
    """
    try:
        from torchrl.collectors.distributed import RayCollector
        from torchrl.collectors.distributed.ray import DEFAULT_RAY_INIT_CONFIG
        from torchrl.collectors.weight_update import WeightUpdaterBase
    except ImportError as err:  # pragma: no cover - depends on the extra
        raise ImportError('collector.backend=ray needs ray: pip install -e ".[ray]"') from err
    from wnepo.collectors.fast import FastCollector

    class NoWeightUpdater(WeightUpdaterBase):
        def _get_server_weights(self):
            return None

        def _maybe_map_weights(self, server_weights):
            return server_weights

        def _sync_weights_with_worker(self, *args, **kwargs):
            return None

        def all_worker_ids(self):
            return []

    class WnepoRayCollector(RayCollector):
        """``RayCollector`` whose weights go to the actors' :meth:`FastCollector.load_policy_weights`."""

        def update_policy_weights_(self, policy_or_weights=None, **kwargs) -> None:
            import ray

            if isinstance(policy_or_weights, TensorDictBase):
                weights = policy_or_weights
            else:
                weights = TensorDict.from_module(policy_or_weights or self.policy).data
            weights = weights.cpu().clone()
            ray.get([c.cascade_execute.remote("load_policy_weights", weights) for c in self.remote_collectors])

        def reset(self) -> None:
            """Reset every actor's env (a new trajectory each), as :meth:`FastCollector.reset`."""
            import ray

            ray.get([c.cascade_execute.remote("reset") for c in self.remote_collectors])

        def runtime_state_dict(self) -> dict:
            """``{"workers": [FastCollector.state_dict(), ...]}`` (what ``wnepo.checkpoint`` saves)."""
            return {"workers": self.state_dict()}

        def load_runtime_state_dict(self, state: dict) -> None:
            self.load_state_dict(list(state["workers"]))

        def iterator(self) -> Iterator[TensorDictBase]:
            for batch in super().iterator():
                yield batch[0] if batch is not None and self.num_collectors == 1 else batch

    if frames_per_batch % num_workers:
        raise ValueError(f"frames_per_batch={frames_per_batch} must be a multiple of num_workers={num_workers}")
    remote = {"num_cpus": num_cpus, "num_gpus": num_gpus or None, "memory": memory}
    # total_frames: RayCollector takes -1 literally (it would stop at once); 2**62 frames is "never"
    return WnepoRayCollector(
        [create_env_fn] * num_workers, policy, frames_per_batch=frames_per_batch, total_frames=2**62,
        collector_class=FastCollector, sync=True,
        collector_kwargs=[{"slot_offset": w, "total_slots": num_workers} for w in range(num_workers)],
        remote_configs=remote, ray_init_config={**DEFAULT_RAY_INIT_CONFIG, **(init or {})},
        weight_updater=NoWeightUpdater())


__all__ = ["make_ray_collector"]
