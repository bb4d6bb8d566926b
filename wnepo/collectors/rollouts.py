"""Whole-episode rollouts of trajectory-centric controllers, on the fast path and optionally in parallel.

:func:`fast_rollout` is ``env.rollout(max_steps, policy, break_when_any_done=True)`` on the fast path: the same
TensorDict ``[L]`` (keys, shapes, values), several times faster on the biped.

:func:`controller_rollouts` runs M episodes per condition (one env and one policy per condition), as the
iLQG-type trainers need them:

* ``backend="local"``: in this process, condition after condition, episode after episode, i.e. exactly the
  sequence of ``env.rollout`` calls it replaces (same noise from the controllers' generators);
* ``backend="process"`` / ``"ray"``: one task per condition, on a pool of worker processes or on Ray. Each
  task receives the condition's env runtime state (:func:`~wnepo.envs.runtime_state.capture_env_state`), so
  its env continues exactly where this process's env stands, and gives its final state back, which is
  restored here. The sampling noise of condition i is seeded with a number drawn (in condition order) from
  the policy's own generator, or from torch's global generator for policies without one, so the results
  are deterministic for a seed but differ from the ``local`` backend's.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any
from weakref import WeakKeyDictionary

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, interaction_type
from torchrl.envs.utils import set_exploration_type

from wnepo.collectors.policy_call import PolicyCaller
from wnepo.collectors.stepper import EnvStepper
from wnepo.envs.runtime_state import capture_env_state, restore_env_state

_STEPPERS: WeakKeyDictionary = WeakKeyDictionary()
_POOLS: dict[int, ProcessPoolExecutor] = {}
_WORKER_ENVS: dict[str, Any] = {}


def _stepper(env) -> EnvStepper:
    stepper = _STEPPERS.get(env)
    if stepper is None:
        stepper = _STEPPERS[env] = EnvStepper(env)
    return stepper


@torch.no_grad()
def fast_rollout(env, policy, max_steps: int) -> TensorDictBase:
    """``env.rollout(max_steps, policy, break_when_any_done=True)`` of the same data, on the fast path.

    The exploration type is the caller's (``set_exploration_type``), as for ``env.rollout``.

    Args:
        env: an env of :func:`wnepo.envs.make_env`.
        policy: a TensorDict policy writing ``"action"``.
        max_steps: T.

    Returns:
        TensorDict ``[L]``, L <= T, time dimension named ``"time"``.
    """
    return _stepper(env).rollout(PolicyCaller(policy), int(max_steps))


def _generator_of(policy) -> torch.Generator | None:
    gen = getattr(policy, "generator", None)
    return gen if isinstance(gen, torch.Generator) else None


def _condition_task(make_args: dict, env_state: dict, policy, seed: int, samples: int, max_steps: int,
                    mode: InteractionType | None):
    """Worker side: ``samples`` episodes from the given env state; returns them and the final env state."""
    torch.set_num_threads(1)
    from wnepo.envs import make_env

    key = repr(sorted(make_args.items()))
    env = _WORKER_ENVS.get(key)
    if env is None:
        args = dict(make_args)
        env = _WORKER_ENVS[key] = make_env(args.pop("name"), **args)
    restore_env_state(env, env_state)
    gen = _generator_of(policy)
    if gen is not None:
        gen.manual_seed(seed)
    else:
        torch.manual_seed(seed)
    with set_exploration_type(mode or InteractionType.RANDOM):
        episodes = [fast_rollout(env, policy, max_steps) for _ in range(samples)]
    return episodes, capture_env_state(env)


def _pool(workers: int) -> ProcessPoolExecutor:
    from wnepo.collectors.process import worker_context

    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=worker_context())
    return pool


def shutdown_pools() -> None:
    """Stop the worker pools of the ``process`` backend (they are otherwise kept for the next iteration)."""
    for pool in _POOLS.values():
        pool.shutdown(cancel_futures=True)
    _POOLS.clear()


def controller_rollouts(
    envs: Sequence[Any],
    policies: Sequence[Any],
    samples: int,
    max_steps: int,
    *,
    backend: str = "local",
    fast: bool = True,
    num_workers: int = 2,
    ray_options: dict | None = None,
    record: Callable[[TensorDictBase], Any] | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[list[TensorDictBase]] | None:
    """``samples`` episodes of ``policies[i]`` on ``envs[i]`` for every condition i (see the module docstring).

    Args:
        envs: one :func:`~wnepo.envs.make_env` env per condition.
        policies: one policy per condition.
        samples: M episodes per condition.
        max_steps: T, the episode cap.
        backend: ``local``, ``process`` or ``ray``.
        fast: False runs TorchRL's ``env.rollout`` instead (``local`` only; the baseline of the benchmarks).
        num_workers: worker processes of the ``process`` backend.
        ray_options: ``{"init": ray.init kwargs, "num_cpus": ..., "num_gpus": ...}`` of the ``ray`` backend.
        record: called on every episode, in condition-then-sample order.
        stop: checked before each episode is taken (recorded); True ends the call.

    Returns:
        ``M`` TensorDicts ``[L]`` per condition, or None when ``stop()`` turned True before all were taken.
    """
    if len(envs) != len(policies):
        raise ValueError(f"need one policy per env, got {len(policies)} policies for {len(envs)} envs")
    if backend == "local":
        out = []
        for env, policy in zip(envs, policies, strict=True):
            episodes = []
            for _ in range(samples):
                if stop is not None and stop():
                    return None
                if fast:
                    episode = fast_rollout(env, policy, max_steps)
                else:
                    with torch.no_grad():
                        episode = env.rollout(max_steps, policy, break_when_any_done=True)
                if record is not None:
                    record(episode)
                episodes.append(episode)
            out.append(episodes)
        return out
    if backend not in ("process", "ray"):
        raise ValueError(f"backend={backend!r} is unknown; valid: local, process, ray")
    if stop is not None and stop():
        return None
    mode = interaction_type()
    tasks = []
    for env, policy in zip(envs, policies, strict=True):
        gen = _generator_of(policy)
        seed = int(torch.randint(0, 2**62, (), generator=gen))
        if gen is not None:  # the worker reseeds its copy; this process's generator stays as it was drawn
            policy = copy.copy(policy)
            policy.generator = torch.Generator()
        tasks.append((env.make_env_args, capture_env_state(env), policy, seed, samples, max_steps, mode))
    if backend == "process":
        pool = _pool(num_workers)
        results = [f.result() for f in [pool.submit(_condition_task, *task) for task in tasks]]
    else:
        results = _ray_run(tasks, ray_options or {})
    out = []
    for env, (episodes, state) in zip(envs, results, strict=True):
        restore_env_state(env, state)
        out.append(episodes)
    for episodes in out:
        for episode in episodes:
            if stop is not None and stop():
                return None
            if record is not None:
                record(episode)
    return out


def _ray_run(tasks: list, options: dict) -> list:
    try:
        import ray
    except ImportError as err:  # pragma: no cover - depends on the extra
        raise ImportError('collector.backend=ray needs ray: pip install -e ".[ray]"') from err
    if not ray.is_initialized():
        ray.init(**(options.get("init") or {}))
    remote = ray.remote(num_cpus=options.get("num_cpus", 1), num_gpus=options.get("num_gpus", 0))(
        _condition_task)
    return ray.get([remote.remote(*task) for task in tasks])


__all__ = ["controller_rollouts", "fast_rollout", "shutdown_pools"]
