"""A tiny linear TorchRL env exposing "state", for running the controller inside collectors."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

HORIZON = 8
DX, DU = 2, 1


class LinearEnv(EnvBase):
    """x' = A x + B u (float32), reward -|x|², no termination (StepCounter truncates)."""

    def __init__(self, x0=(1.0, -0.5)):
        super().__init__(batch_size=torch.Size([]))
        self.A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
        self.B = torch.tensor([[0.0], [0.1]])
        self.x0 = torch.tensor(x0)
        self.observation_spec = Composite(state=Unbounded(shape=(DX,), dtype=torch.float32))
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(DU,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)

    def _reset(self, tensordict=None):
        self._x = self.x0.clone()
        return TensorDict(state=self._x.clone(), batch_size=[])

    def _step(self, tensordict):
        u = tensordict["action"]
        self._x = self.A @ self._x + self.B @ u
        return TensorDict(
            state=self._x.clone(),
            reward=-(self._x**2).sum().reshape(1),
            done=torch.zeros(1, dtype=torch.bool),
            terminated=torch.zeros(1, dtype=torch.bool),
            batch_size=[],
        )

    def _set_seed(self, seed):
        return seed


def make_env():
    return TransformedEnv(LinearEnv(), StepCounter(max_steps=HORIZON))
