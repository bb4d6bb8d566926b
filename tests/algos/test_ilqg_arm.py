"""``ilqg`` with fitted dynamics reaches the cost that the known (MuJoCo) dynamics reach, on a 2-link arm swinging
up against gravity (a dm_control task written here, with a ``"state"`` key), within 10 iterations of 5 samples:
the paper's claim for §3.2.1 that a few rollouts and the GMM prior make the fit good enough for the LQR of §3.2.2."""

from __future__ import annotations

import collections

import numpy as np
import torch
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base
from torchrl.envs import DMControlWrapper, DoubleToFloat, StepCounter, TransformedEnv

from wnepo.control import QuadraticCost
from wnepo.control.mujoco_dynamics import ControlStepModel
from wnepo.envs.factory import tangent_state
from wnepo.experts.ilqg import ILQGSettings, ILQGTrainer, pad_episodes, pd_stance_controller

ARM_XML = """
<mujoco model="two_link_arm">
  <option timestep="0.01" gravity="0 0 -9.81"/>
  <default><joint damping="0.05"/><geom type="capsule" size="0.03" density="500"/></default>
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0"/>
      <geom fromto="0 0 0 0 0 -0.3"/>
      <body name="lower" pos="0 0 -0.3">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <geom fromto="0 0 0 0 0 -0.3"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" gear="2"/>
    <motor joint="elbow" gear="1"/>
  </actuator>
</mujoco>
"""
HORIZON = 40
CONTROL_TIMESTEP = 0.04
TARGET = np.array([1.2, 0.6])  # shoulder, elbow angles to reach (rad)
ITERATIONS = 10


class ArmTask(base.Task):
    """Start hanging at rest; the reward is minus :class:`ArmCost`'s state terms."""

    def initialize_episode(self, physics):
        physics.data.qpos[:] = 0.0
        physics.data.qvel[:] = 0.0

    def get_observation(self, physics):
        state = tangent_state(physics)
        return collections.OrderedDict(observation=state.copy(), state=state,
                                       torso_x=np.array([physics.data.xipos[1, 0]]),
                                       condition=np.array([0], dtype=np.int64))

    def get_reward(self, physics):
        q, qd = physics.data.qpos, physics.data.qvel
        return -float(np.sum((q - TARGET) ** 2) + 0.01 * np.sum(qd**2))


def make_arm_env(seed: int = 0) -> TransformedEnv:
    physics = dm_mujoco.Physics.from_xml_string(ARM_XML)
    env = control.Environment(physics, ArmTask(random=seed), time_limit=HORIZON * CONTROL_TIMESTEP,
                              control_timestep=CONTROL_TIMESTEP)
    env = TransformedEnv(DMControlWrapper(env))
    env.append_transform(DoubleToFloat())
    env.append_transform(StepCounter())
    env.set_seed(seed)
    return env


class ArmCost:
    """Σ_{t>=1} |q_t − q*|² + 0.01 |q̇_t|² + 0.01 Σ_t |u_t|² on the T + 1 points (exactly quadratic)."""

    def __init__(self, horizon: int = HORIZON, action_weight: float = 0.01):
        P, dX, dU = horizon + 1, 4, 2
        self.horizon = horizon
        C = torch.zeros(P, dX + dU, dX + dU, dtype=torch.float64)
        c = torch.zeros(P, dX + dU, dtype=torch.float64)
        c0 = torch.zeros(P, dtype=torch.float64)
        target = torch.as_tensor(TARGET, dtype=torch.float64)
        C[1:, [0, 1], [0, 1]] = 2.0
        C[1:, [2, 3], [2, 3]] = 0.02
        c[1:, :2] = -2.0 * target
        c0[1:] = float((target**2).sum())
        C[:, [4, 5], [4, 5]] = 2.0 * action_weight
        self.quadratic = QuadraticCost(C, c, c0)

    def quadratize(self, X, U):
        return self.quadratic

    def __call__(self, X, U, alive=None):
        return self.quadratic(X, U)


def run(dynamics: str, seed: int = 0) -> tuple[list[float], ILQGTrainer]:
    """Cost of the noise-free controller after each of ``ITERATIONS`` iterations."""
    torch.set_num_threads(1)
    env, check = make_arm_env(seed), make_arm_env(seed + 1)
    generator = torch.Generator().manual_seed(seed)
    x0 = env.reset()["state"].to(torch.float64)
    model = env.base_env._env.physics.model.ptr
    start = pd_stance_controller(model, x0, HORIZON + 1, kp=2.0, kd=0.2, std=0.3, generator=generator)
    step_model = ControlStepModel.from_env(env) if dynamics == "mujoco" else None
    settings = ILQGSettings(samples_per_condition=5, kl_step=1.0, dynamics=dynamics,
                            prior_min_samples_per_cluster=20)
    trainer = ILQGTrainer(settings, ArmCost(), [start], HORIZON, step_model=step_model, seed=seed,
                          controller_kwargs={"generator": generator})
    costs = []
    for _ in range(ITERATIONS):
        entry = trainer.step([env])
        assert not entry.conditions[0].notes, entry.conditions[0].notes
        episode = trainer.deterministic_rollouts([check])[0]
        smp = pad_episodes([episode], HORIZON)
        costs.append(float(ArmCost()(smp.X, smp.U).sum()))
    return costs, trainer


def test_fitted_dynamics_reach_the_known_dynamics_cost():
    known, _ = run("mujoco")
    fitted, trainer = run("fitted")
    initial = 72.0  # the PD hold at the bottom: 1.8 per step away from the target for 40 steps
    assert known[-1] < 0.2 * initial, known
    assert min(fitted) <= 1.05 * known[-1], (fitted, known)
    assert fitted[-1] <= 1.05 * known[-1], (fitted, known)
    state = trainer.conditions[0]
    assert 1e-8 < state.eta < 1e16  # a reachable KL target: η strictly inside its bounds
    assert state.prior.gmm is not None and len(state.prior.points) == 20  # the prior pools 4 iterations
