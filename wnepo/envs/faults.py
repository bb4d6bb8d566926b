"""Simulator blow-ups end the episode, as a termination, instead of the run.

MuJoCo signals a diverging simulation by warnings (dm_control raises them as ``PhysicsError``) or by
non-finite numbers. :func:`guard_simulator` makes a dm_control ``Environment`` catch both at every control
step: a step that raises, or that yields a non-finite state, observation or reward, or that was given a
non-finite action, is undone (the physics and the task's arrays go back to their state before the step), and the
episode ends there
as *terminated* with reward 0 and the observation of that restored, finite state; its ``"sim_fault"``
observation is 1 (0 on every other step), so that ``curve.csv`` counts it (column ``fault``) and nothing
non-finite reaches a buffer or a loss. Each fault is logged as a warning that names the step and the cause.

Example:
    >>> import numpy as np
    >>> from wnepo.envs import make_env
    >>> env = make_env("biped", seed=0).base_env._env  # make_env guards its dm_control env
    >>> _ = env.reset()
    >>> ts = env.step(np.full(6, np.nan))
    >>> ts.last(), ts.discount, ts.reward, int(ts.observation["sim_fault"][0])
    (True, 0.0, 0.0, 1)
    >>> bool(np.isfinite(ts.observation["observation"]).all())
    True
"""

from __future__ import annotations

import logging

import dm_env
import numpy as np
from dm_control.rl import control

log = logging.getLogger(__name__)

FAULT_KEY = "sim_fault"


def guard_simulator(env: control.Environment) -> None:
    """Swap ``env``'s class for a subclass whose ``step`` handles faults as the module docstring says."""
    base_cls = type(env)
    if getattr(base_cls, "_wnepo_guarded", False):
        return
    env.__class__ = type(f"Guarded{base_cls.__name__}", (base_cls,), {"_wnepo_guarded": True, "step": _guarded_step,
                                                                     "reset": _guarded_reset})
    env.task._wnepo_sim_fault = False


def fault_flag(task) -> np.ndarray:
    """The ``"sim_fault"`` observation of ``task``: int64 ``(1,)``, 1 right after a faulted step."""
    return np.array([1 if getattr(task, "_wnepo_sim_fault", False) else 0], dtype=np.int64)


def _guarded_reset(self):
    self.task._wnepo_sim_fault = False
    return control.Environment.reset(self)


def _finite(ts) -> bool:
    values = ts.observation.values() if isinstance(ts.observation, dict) else [ts.observation]
    return bool(np.isfinite(ts.reward)) and all(np.isfinite(np.asarray(v, dtype=np.float64)).all() for v in values)


def _guarded_step(self, action):
    if self._reset_next_step:
        return self.reset()
    physics = self.physics
    before, time, steps = physics.get_state().copy(), float(physics.data.time), self._step_count
    task_arrays = {k: v.copy() for k, v in vars(self.task).items() if isinstance(v, np.ndarray)}
    cause = None
    if not np.isfinite(np.asarray(action, dtype=np.float64)).all():
        cause = "a non-finite action"
    else:
        try:
            ts = control.Environment.step(self, action)
        except control.PhysicsError as err:
            cause = f"MuJoCo: {str(err).strip()}"
        else:
            data = physics.data
            if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()) or not _finite(ts):
                cause = "a non-finite state, observation or reward"
            else:
                return ts
    with physics.reset_context():
        physics.set_state(before)
    physics.data.time = time
    for k, v in task_arrays.items():  # e.g. the biped's last action, part of its observation
        setattr(self.task, k, v)
    self.task._wnepo_sim_fault = True
    self._step_count = steps + 1
    self._reset_next_step = True
    log.warning("simulator fault at control step %d: %s; the episode ends there (terminated)", steps + 1, cause)
    observation = self.task.get_observation(physics)
    return dm_env.TimeStep(dm_env.StepType.LAST, 0.0, 0.0, observation)


__all__ = ["FAULT_KEY", "fault_flag", "guard_simulator"]
