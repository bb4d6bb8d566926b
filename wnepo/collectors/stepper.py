"""Step the dm_control env under a :func:`wnepo.envs.make_env` env directly, with numpy, and hand back TensorDicts.

TorchRL's env stack (``TransformedEnv`` → ``DMControlWrapper``, ``DoubleToFloat``, ``StepCounter``) builds a
TensorDict, checks specs and runs two transforms at every step; on the biped that costs as much as the
simulation (``benchmarks/RESULTS.md``). :class:`EnvStepper` does what that stack does, step for step, on the
dm_control ``Environment`` itself: it writes every observation into preallocated numpy rows (float64
observations cast to float32 on the write, as ``DoubleToFloat`` does), counts steps as ``StepCounter``
does, maps dm_control's ``LAST`` step to ``terminated`` (discount 0) or ``truncated`` (discount 1) as
``DMControlWrapper`` does, and converts the rows to tensors once per batch. The policy is still evaluated on
every step, on float32 tensors that are views of those rows.

The data are those of the TorchRL path: the same keys, shapes, dtypes and values (``tests/collectors``).
Only envs with exactly the transforms of ``make_env`` are accepted; anything else raises a ``ValueError``
that names the plain TorchRL path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import DMControlWrapper, DoubleToFloat, StepCounter, TransformedEnv

from wnepo.collectors.policy_call import PolicyCaller
from wnepo.envs.runtime_state import dm_env_of

DONE_KEYS = ("done", "terminated", "truncated")
STEP_KEY = "step_count"


def _np_dtype(dtype: torch.dtype) -> np.dtype:
    return torch.empty((), dtype=dtype).numpy().dtype


@dataclass(frozen=True)
class Layout:
    """The TensorDict layout of an env: observation keys with their (outer) dtype and shape.

    Attributes:
        obs: ``{key: (numpy dtype, shape)}`` for every observation but the step count, in spec order.
        reward_dtype: numpy dtype of ``("next", "reward")`` (shape ``(1,)``).
        action_key: the action key.
    """

    obs: dict
    reward_dtype: np.dtype
    action_key: str = "action"


def check_env(env) -> Layout:
    """The :class:`Layout` of a ``make_env`` env; ``ValueError`` for any other env stack.

    Args:
        env: ``TransformedEnv(DMControlWrapper(...), Compose(DoubleToFloat(), StepCounter()))``, unbatched.
    """
    why = None
    if not isinstance(env, TransformedEnv) or not isinstance(env.base_env, DMControlWrapper):
        why = f"a TransformedEnv over DMControlWrapper is needed, got {type(env).__name__}"
    elif tuple(type(t) for t in env.transform) != (DoubleToFloat, StepCounter):
        names = [type(t).__name__ for t in env.transform]
        why = f"the transforms must be exactly DoubleToFloat, StepCounter, got {names}"
    elif env.transform[1].max_steps is not None or list(env.transform[1].step_count_keys) != [STEP_KEY]:
        why = "StepCounter must have max_steps=None and the key 'step_count'"
    elif env.batch_size != torch.Size([]) or env.base_env.wrapper_frame_skip != 1:
        why = "the env must be unbatched, with no frame skip"
    if why is not None:
        raise ValueError(f"the fast collection path steps make_env envs only: {why}; use collector.fast=false")
    spec = env.observation_spec
    obs = {k: (_np_dtype(spec[k].dtype), tuple(spec[k].shape)) for k in spec.keys() if k != STEP_KEY}
    return Layout(obs=obs, reward_dtype=_np_dtype(env.reward_spec.dtype), action_key=env.action_key)


class EnvStepper:
    """One env, stepped directly; keeps the carrier (the observation the next action is computed from).

    Args:
        env: an env of :func:`wnepo.envs.make_env` (kept: its seed, its specs and its ``reset`` are used).

    Attributes:
        env: the TorchRL env.
        dm_env: the dm_control ``Environment`` under it.
        layout: the :class:`Layout`.
        carrier: ``{key: numpy (shape,)}`` root observations of the next step.
        step_count: the step count of the carrier (0 after a reset).
    """

    def __init__(self, env):
        self.layout = check_env(env)
        self.env = env
        self.dm_env = dm_env_of(env)
        self.carrier: dict[str, np.ndarray] = {}
        self.step_count = 0

    # ------------------------------------------------------------------------------------------- carrier

    def set_carrier(self, td: TensorDictBase) -> None:
        """Take the carrier from a TorchRL reset/step TensorDict (root keys)."""
        self.carrier = {k: td.get(k).numpy().astype(dt).reshape(shape) for k, (dt, shape) in self.layout.obs.items()}
        self.step_count = int(td.get(STEP_KEY).reshape(()))

    def carrier_td(self) -> TensorDict:
        """The carrier as a TensorDict ``[]`` with the observation keys and ``step_count`` ``(1,)``."""
        out = {k: torch.from_numpy(v.copy()) for k, v in self.carrier.items()}
        out[STEP_KEY] = torch.tensor([self.step_count], dtype=torch.int64)
        return TensorDict(out, batch_size=[])

    def reset(self) -> None:
        """``dm_env.reset()`` into the carrier (what the TorchRL env's reset does)."""
        ts = self.dm_env.reset()
        self.carrier = {k: np.asarray(ts.observation[k]).astype(dt).reshape(shape)
                        for k, (dt, shape) in self.layout.obs.items()}
        self.step_count = 0

    # ------------------------------------------------------------------------------------------- stepping

    def run(self, policy: PolicyCaller, frames: int, *, stop_on_done: bool = False,
            on_reset: Callable[[], None] | None = None) -> tuple[TensorDict, np.ndarray]:
        """Up to ``frames`` steps from the carrier; a done step resets the env (unless ``stop_on_done``).

        Args:
            policy: a :class:`~wnepo.collectors.policy_call.PolicyCaller`.
            frames: the number of steps F.
            stop_on_done: stop after the first done step (``env.rollout(break_when_any_done=True)``), leaving
                the carrier at the last ``next`` observation.
            on_reset: called after each reset (the collector starts a new trajectory id there).

        Returns:
            The TensorDict ``[L]`` (L = F, or fewer with ``stop_on_done``) with the root keys, the policy's
            outputs and ``("next", ...)`` (observations, ``step_count``, ``reward``, ``done``, ``terminated``,
            ``truncated``), and ``new_traj`` bool ``(L,)``: True at steps whose trajectory starts after a reset
            that happened within this call, i.e. the step after each done.
        """
        lay = self.layout
        root = {k: np.empty((frames, *shape), dtype=dt) for k, (dt, shape) in lay.obs.items()}
        nxt = {k: np.empty((frames, *shape), dtype=dt) for k, (dt, shape) in lay.obs.items()}
        reward = np.empty((frames, 1), dtype=lay.reward_dtype)
        terminated = np.zeros((frames, 1), dtype=bool)
        truncated = np.zeros((frames, 1), dtype=bool)
        steps = np.empty((frames, 1), dtype=np.int64)
        new_traj = np.zeros(frames, dtype=bool)
        outputs: dict = {}
        dm_env, carrier, count = self.dm_env, self.carrier, self.step_count
        torch_rows = {k: torch.from_numpy(root[k]) for k in policy.in_obs_keys(lay.obs)}
        step_rows = torch.from_numpy(steps)
        length = frames
        for t in range(frames):
            for k, v in carrier.items():
                root[k][t] = v
            steps[t, 0] = count
            out = policy({k: v[t] for k, v in torch_rows.items()}, step_rows[t])
            for k, v in out.items():
                lst = outputs.get(k)
                if lst is None:
                    outputs[k] = [v]
                else:
                    lst.append(v)
            ts = dm_env.step(out[lay.action_key].numpy().astype(np.float64))
            obs = ts.observation
            for k in nxt:
                nxt[k][t] = obs[k]
            reward[t, 0] = ts.reward
            if ts.step_type.last():
                if np.isclose(ts.discount, 1):
                    truncated[t, 0] = True
                else:
                    terminated[t, 0] = True
                if stop_on_done:
                    carrier = {k: nxt[k][t] for k in nxt}
                    count += 1
                    length = t + 1
                    break
                ts = dm_env.reset()
                carrier = {k: np.asarray(ts.observation[k]).astype(dt).reshape(shape)
                           for k, (dt, shape) in lay.obs.items()}
                count = 0
                if t + 1 < frames:
                    new_traj[t + 1] = True
                if on_reset is not None:
                    on_reset()
            else:
                carrier = {k: nxt[k][t] for k in nxt}
                count += 1
        # the carrier must not alias this batch's rows (the caller may write into the returned tensors)
        self.carrier = {k: np.array(v) for k, v in carrier.items()}
        self.step_count = count
        return self._assemble(root, nxt, reward, terminated, truncated, steps, outputs, length), new_traj[:length]

    @staticmethod
    def _assemble(root, nxt, reward, terminated, truncated, steps, outputs, length) -> TensorDict:
        def t(a):
            return torch.from_numpy(a[:length])

        done = terminated | truncated
        false = torch.zeros(length, 1, dtype=torch.bool)
        data = {k: t(v) for k, v in root.items()}
        data[STEP_KEY] = t(steps)
        data.update(done=false, terminated=false.clone(), truncated=false.clone())
        for k, v in outputs.items():
            data[k] = torch.stack(v)
        nx = {k: t(v) for k, v in nxt.items()}
        nx[STEP_KEY] = t(steps) + 1
        nx.update(reward=t(reward), done=t(done), terminated=t(terminated), truncated=t(truncated))
        data["next"] = TensorDict(nx, batch_size=[length])
        td = TensorDict(data, batch_size=[length])
        td.refine_names(..., "time")
        return td

    def rollout(self, policy: PolicyCaller, max_steps: int) -> TensorDict:
        """``env.rollout(max_steps, policy, break_when_any_done=True)``: reset, then steps until done.

        Returns:
            The TensorDict ``[L]``, L <= ``max_steps``, with the keys of :meth:`run`.
        """
        self.reset()
        td, _ = self.run(policy, max_steps, stop_on_done=True)
        return td


__all__ = ["DONE_KEYS", "STEP_KEY", "EnvStepper", "Layout", "check_env"]
