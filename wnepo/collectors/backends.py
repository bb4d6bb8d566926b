"""The collector that the config's ``collector:`` block names, and the checks of that block.

``collector.backend``:

* ``local`` (default): in the trainer's process, :class:`~wnepo.collectors.FastCollector` over
  ``num_workers`` envs (``collector.fast=false``: TorchRL's plain ``Collector``, or ``MultiSyncCollector``
  with one env per worker process);
* ``process``: :class:`~wnepo.collectors.ProcessCollector`, one worker process per env on this machine;
* ``ray``: TorchRL's ``RayCollector`` over a Ray cluster (:mod:`wnepo.collectors.ray_backend`), one actor per
  env, ``collector.ray.num_gpus`` GPUs per actor (0 unless set).

For a seed, the three fast backends yield the same data for the same ``num_workers``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from wnepo.errors import ConfigError

#: Valid values of ``collector.backend``.
BACKENDS = ("local", "process", "ray")


def _get(cfg, key, default=None):
    return cfg.get(key, default) if cfg is not None else default


def validate_collector_config(collector: Mapping[str, Any]) -> None:
    """One-line :class:`~wnepo.errors.ConfigError` for a bad ``collector.*`` value."""
    backend = _get(collector, "backend", "local")
    if backend not in BACKENDS:
        raise ConfigError(f"collector.backend={backend!r} is unknown; valid: {', '.join(BACKENDS)}")
    workers = _get(collector, "num_workers", 1)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"collector.num_workers={workers!r} must be an integer > 0")
    fast = _get(collector, "fast", True)
    if not isinstance(fast, bool):
        raise ConfigError(f"collector.fast={fast!r} must be true or false")
    if not fast and backend != "local":
        raise ConfigError(f"collector.fast=false (TorchRL's plain collectors) needs collector.backend=local, "
                          f"got {backend!r}")
    ray = _get(collector, "ray", None)
    for key in ("num_cpus", "num_gpus"):
        value = _get(ray, key, 0)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value < 0:
            raise ConfigError(f"collector.ray.{key}={value!r} must be a number >= 0")


def ray_options(collector: Mapping[str, Any]) -> dict:
    """``make_ray_collector`` keyword arguments from ``collector.ray``."""
    ray = _get(collector, "ray", None)
    init = _get(ray, "init", None)
    init = dict(init or {})
    return {"init": {k: v for k, v in init.items() if v is not None} or None,
            "num_cpus": float(_get(ray, "num_cpus", 1)), "num_gpus": float(_get(ray, "num_gpus", 0))}


def rollout_options(collector: Mapping[str, Any] | None) -> dict:
    """:func:`~wnepo.collectors.rollouts.controller_rollouts` keyword arguments from the ``collector`` block."""
    if collector is None:
        return {}
    validate_collector_config(collector)
    return {"backend": _get(collector, "backend", "local"), "fast": bool(_get(collector, "fast", True)),
            "num_workers": int(_get(collector, "num_workers", 1)), "ray_options": ray_options(collector)}


def make_collector(collector: Mapping[str, Any], create_env_fn, policy: Any, *, seed: int,
                   frames_per_batch: int | None = None):
    """The seeded collector of ``collector.backend`` for ``policy``; ``frames_per_batch`` defaults to
    ``collector.frames_per_batch``, rounded down to a multiple of ``collector.num_workers``.

    Args:
        collector: the config's ``collector`` block as a plain mapping (``OmegaConf.to_container``).
        create_env_fn: a picklable ``() -> env`` of :func:`wnepo.envs.make_env` (ideally seeded with ``seed``,
            so that the carrier a collector takes at construction does not depend on the OS entropy).
        policy: the policy module.
        seed: passed to ``set_seed``.
    """
    validate_collector_config(collector)
    backend = _get(collector, "backend", "local")
    workers = int(_get(collector, "num_workers", 1))
    frames = int(frames_per_batch or collector["frames_per_batch"])
    frames = max(frames - frames % workers, workers)
    if backend == "local" and not _get(collector, "fast", True):
        from torchrl.collectors import Collector, MultiSyncCollector
        from torchrl.weight_update import SharedMemWeightSyncScheme

        if workers > 1:
            # Workers keep a private copy of the weights and see new ones only at update_policy_weights_().
            out = MultiSyncCollector([create_env_fn] * workers, policy, frames_per_batch=frames, total_frames=-1,
                                     weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
        else:
            # The policy is feed-forward: it needs no env transform (TorchRL 0.15 would warn about InitTracker).
            out = Collector(create_env_fn, policy, frames_per_batch=frames, total_frames=-1,
                            auto_register_policy_transforms=False)
    elif backend == "local":
        from wnepo.collectors.fast import FastCollector

        out = FastCollector([create_env_fn] * workers, policy, frames_per_batch=frames)
    elif backend == "process":
        from wnepo.collectors.process import ProcessCollector

        out = ProcessCollector(create_env_fn, policy, num_workers=workers, frames_per_batch=frames)
    else:
        from wnepo.collectors.ray_backend import make_ray_collector

        out = make_ray_collector(create_env_fn, policy, num_workers=workers, frames_per_batch=frames,
                                 **ray_options(collector))
    out.set_seed(int(seed))
    return out


__all__ = ["BACKENDS", "make_collector", "ray_options", "rollout_options", "validate_collector_config"]
