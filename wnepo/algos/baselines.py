"""Policies without learning: ``zero`` (no torque) and ``random`` (uniform actions). They exercise the whole
pipeline (collection, curve, evaluation, results) and give the floor every method must beat."""

from __future__ import annotations

from abc import abstractmethod

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

from wnepo.algos.base import Algorithm


class ZeroPolicy(TensorDictModuleBase):
    """Writes ``"action"`` = 0 of the action spec's shape and dtype."""

    in_keys = []
    out_keys = ["action"]

    def __init__(self, action_spec):
        super().__init__()
        self.action_spec = action_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, *self.action_spec.shape[-1:])
        return tensordict.set("action", torch.zeros(shape, dtype=self.action_spec.dtype))


class _FixedPolicyAlgorithm(Algorithm):
    @abstractmethod
    def _make_policy(self, action_spec):
        """The fixed policy for an env with this action spec."""

    def _policy(self):
        if not hasattr(self, "_cached_policy"):
            env = self.run.make_env()
            self._cached_policy = self._make_policy(env.action_spec)
            env.close()
        return self._cached_policy

    def train(self) -> None:
        collector = Collector(self.run.env_factory(), self._policy(),
                              frames_per_batch=int(self.cfg.collector.frames_per_batch), total_frames=-1,
                              auto_register_policy_transforms=False)
        collector.set_seed(int(self.cfg.seed))
        # The collector reset its env when it was built, before the seed: without this reset the first
        # episode would start from an unseeded draw and runs with the same seed would differ.
        collector.reset()
        try:
            for batch in collector:
                self.run.recorder.record_batch(batch)
                if self.run.recorder.exhausted:
                    break
        finally:
            collector.shutdown()

    def evaluation_policy(self, trial: int):
        return self._policy(), {}


class ZeroAlgorithm(_FixedPolicyAlgorithm):
    name = "zero"

    def _make_policy(self, action_spec):
        return ZeroPolicy(action_spec)


class RandomAlgorithm(_FixedPolicyAlgorithm):
    name = "random"

    def _make_policy(self, action_spec):
        return RandomPolicy(action_spec)
