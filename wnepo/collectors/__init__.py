"""Fast collection: the dm_control env stepped directly, TorchRL's TensorDicts and collector interface kept.

* :class:`~wnepo.collectors.fast.FastCollector`: an iterable collector over one or more envs in this
  process; the same batches as ``torchrl.collectors.Collector`` for the same seeds.
* :class:`~wnepo.collectors.process.ProcessCollector`: one worker process per env (``collector.backend=process``).
* :func:`~wnepo.collectors.ray_backend.make_ray_collector`: TorchRL's ``RayCollector`` with fast collectors as
  its remote actors (``collector.backend=ray``).
* :func:`~wnepo.collectors.backends.make_collector`: the collector that ``collector.*`` of the config names.
* :func:`~wnepo.collectors.rollouts.controller_rollouts`: ``env.rollout(break_when_any_done=True)`` of the
  same data, for trajectory-centric controllers.

Example:
    >>> import torch
    >>> from tensordict.nn import TensorDictModule
    >>> from wnepo.envs import make_env
    >>> from wnepo.collectors import fast_rollout
    >>> policy = TensorDictModule(torch.nn.Linear(29, 6), in_keys=["observation"], out_keys=["action"])
    >>> episode = fast_rollout(make_env("biped", seed=0), policy, max_steps=5)
    >>> episode.shape, episode["next", "reward"].shape
    (torch.Size([5]), torch.Size([5, 1]))
"""

import importlib

#: Public name -> the module that defines it; imported on first use, so that the config checks of
#: :mod:`wnepo.collectors.backends` run without importing torch.
_EXPORTS = {"BACKENDS": "backends", "make_collector": "backends", "validate_collector_config": "backends",
            "FastCollector": "fast", "ProcessCollector": "process", "controller_rollouts": "rollouts",
            "fast_rollout": "rollouts", "EnvStepper": "stepper"}


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


__all__ = ["BACKENDS", "EnvStepper", "FastCollector", "ProcessCollector", "controller_rollouts", "fast_rollout",
           "make_collector", "validate_collector_config"]
