"""Evaluate a TensorDict policy on one step's tensors with as little TensorDict machinery as it allows.

A :class:`PolicyCaller` is called with the root observations of one step (float32/int64 tensors, unbatched)
and returns the entries the policy writes (``"action"``, and e.g. ``"loc"``, ``"scale"``,
``"action_log_prob"``). A plain ``TensorDictModule`` (string keys) is called through its inner module on the
tensors themselves, which is exactly what its ``forward`` computes; any other policy (``ProbabilisticActor``,
:class:`~wnepo.control.LinearGaussianController`, sequences) is called on a small TensorDict holding only
its ``in_keys``. Either way the policy's own code computes the values, so they equal the TorchRL path's.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

STEP_KEY = "step_count"


class PolicyCaller:
    """``caller(obs: {key: tensor (shape,)}, step_count: int64 (1,)) -> {out_key: tensor}``.

    Args:
        policy: a TensorDict module (or any callable ``td -> td``) with ``in_keys`` naming root keys.
    """

    def __init__(self, policy):
        self.policy = policy
        in_keys = getattr(policy, "in_keys", None)
        self.in_keys = None if in_keys is None else [k if isinstance(k, str) else k[0] for k in in_keys]
        self._direct = (
            type(policy) is TensorDictModule
            and all(isinstance(k, str) for k in policy.in_keys)
            and all(isinstance(k, str) for k in policy.out_keys)
            and not getattr(policy, "out_to_in_map", False)
        )

    def in_obs_keys(self, obs_keys) -> list[str]:
        """The observation keys the policy reads (all of them when it does not say)."""
        if self.in_keys is None:
            return list(obs_keys)
        return [k for k in obs_keys if k in self.in_keys]

    def __call__(self, obs: dict, step_count: torch.Tensor) -> dict:
        if self._direct:
            policy = self.policy
            args = [step_count if k == STEP_KEY else obs[k] for k in policy.in_keys]
            out = policy.module(*args)
            if isinstance(out, torch.Tensor):
                out = (out,)
            return dict(zip(policy.out_keys, out, strict=True))
        inputs = dict(obs)
        if self.in_keys is None or STEP_KEY in self.in_keys:
            inputs[STEP_KEY] = step_count
        td = self.policy(TensorDict(inputs, batch_size=[]))
        return {k: v for k, v in td.items() if k not in inputs}


__all__ = ["PolicyCaller"]
