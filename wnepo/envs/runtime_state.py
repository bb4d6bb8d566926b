"""Capture and restore the runtime state of a dm_control env, so that a run resumes byte-identically.

What an env built by :func:`wnepo.envs.make_env` holds between two steps, beyond its fixed model:

* MuJoCo's full integration state (``mj_getState(..., mjSTATE_INTEGRATION)``: time, qpos, qvel, act,
  warm-start accelerations, controls, applied forces, mocap, user data);
* the model fields a task may redraw at reset: ``geom_solref``, ``geom_solimp``, ``geom_friction`` (the
  biped's contact stiffness and damping, :meth:`wnepo.envs.biped.physics.Physics.set_contact_parameters`);
* the dm_control ``Environment``'s step counter and its reset-next-step flag;
* the task's ``numpy.random.RandomState`` (``task.random``: reset distribution, contact noise);
* the task's numpy array and plain scalar attributes (the biped's last applied action, part of its
  observation; flags such as the simulator-fault marker of :mod:`wnepo.envs.faults`).

:func:`capture_env_state` returns tensors and plain Python data only, so the result can be stored with
``torch.save`` and read back with ``torch.load(weights_only=True)``. TorchRL's transforms of ``make_env``
(``DoubleToFloat``, ``StepCounter``) keep no state between steps: the step count travels in the carrier
TensorDict that the collectors keep.

Example:
    >>> import torch
    >>> from wnepo.envs import make_env
    >>> from wnepo.envs.runtime_state import capture_env_state, restore_env_state
    >>> env = make_env("biped", seed=0)
    >>> td = env.rollout(3, break_when_any_done=False)
    >>> state = capture_env_state(env)
    >>> _ = torch.manual_seed(0)  # the rollouts draw random actions
    >>> a = env.rollout(2, auto_reset=False, tensordict=td[-1]["next"].clone(), break_when_any_done=False)
    >>> restore_env_state(env, state)
    >>> _ = torch.manual_seed(0)
    >>> b = env.rollout(2, auto_reset=False, tensordict=td[-1]["next"].clone(), break_when_any_done=False)
    >>> bool((a["next", "observation"] == b["next", "observation"]).all())
    True
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import torch

from wnepo.plain import random_state_from_plain, random_state_to_plain

#: Model fields a task may change at reset (the biped's contact parameters live in ``geom_solref``).
MODEL_FIELDS = ("geom_solref", "geom_solimp", "geom_friction")

_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


def dm_env_of(env) -> Any:
    """The dm_control ``Environment`` under a TorchRL env (``TransformedEnv``/``DMControlWrapper``) or itself."""
    base = getattr(env, "base_env", env)
    inner = getattr(base, "_env", base)
    if not hasattr(inner, "physics") or not hasattr(inner, "task"):
        raise TypeError(f"expected a dm_control env or a TorchRL wrapper of one, got {type(env).__name__}")
    return inner


def capture_env_state(env) -> dict:
    """The runtime state of ``env`` (see the module docstring) as tensors and plain data.

    Args:
        env: a TorchRL env from :func:`wnepo.envs.make_env`, or a dm_control ``Environment``.

    Returns:
        ``{"physics": float64 (mj_stateSize,), "model": {field: float64 (ngeom, k)}, "step_count": int,
        "reset_next_step": bool, "random": {"name", "keys": int64 (624,), "pos": int, "has_gauss": int,
        "cached_gaussian": float}, "task": {attribute: tensor}, "task_scalars": {attribute: bool | int | float}}``.
    """
    dm_env = dm_env_of(env)
    physics, task = dm_env.physics, dm_env.task
    model, data = physics.model.ptr, physics.data.ptr
    flat = np.empty(mujoco.mj_stateSize(model, _INTEGRATION))
    mujoco.mj_getState(model, data, flat, _INTEGRATION)
    random_state = task.random.get_state()
    if random_state[0] != "MT19937":
        raise ValueError(f"task.random uses the bit generator {random_state[0]!r}; only MT19937 is supported")
    return {
        "physics": torch.from_numpy(flat),
        "model": {f: torch.from_numpy(np.array(getattr(model, f))) for f in MODEL_FIELDS},
        "step_count": int(dm_env._step_count),
        "reset_next_step": bool(dm_env._reset_next_step),
        "random": random_state_to_plain(random_state),
        "task": {k: torch.from_numpy(v.copy()) for k, v in vars(task).items() if isinstance(v, np.ndarray)},
        "task_scalars": {k: v for k, v in vars(task).items() if type(v) in (bool, int, float)},
    }


def restore_env_state(env, state: dict) -> None:
    """Inverse of :func:`capture_env_state`, in place; derived quantities are recomputed (``mj_forward``).

    Raises:
        ValueError: when the state is of a model of another size.
    """
    dm_env = dm_env_of(env)
    physics, task = dm_env.physics, dm_env.task
    model, data = physics.model.ptr, physics.data.ptr
    flat = np.ascontiguousarray(state["physics"].numpy(), dtype=np.float64)
    size = mujoco.mj_stateSize(model, _INTEGRATION)
    if flat.shape != (size,):
        raise ValueError(f"physics state has shape {tuple(flat.shape)}, this model's integration state is ({size},)")
    for f in MODEL_FIELDS:
        getattr(model, f)[:] = state["model"][f].numpy()
    mujoco.mj_setState(model, data, flat, _INTEGRATION)
    mujoco.mj_forward(model, data)
    dm_env._step_count = int(state["step_count"])
    dm_env._reset_next_step = bool(state["reset_next_step"])
    random = np.random.RandomState()
    random.set_state(random_state_from_plain(state["random"]))
    task._random = random
    for k, v in state["task"].items():
        setattr(task, k, v.numpy().copy())
    for k, v in state.get("task_scalars", {}).items():
        setattr(task, k, v)


__all__ = ["MODEL_FIELDS", "capture_env_state", "dm_env_of", "restore_env_state"]
