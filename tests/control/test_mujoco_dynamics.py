"""Known dynamics: the whole-control-step model against the env, a system where finite differences are exact,
and an independent oracle (the chain rule over MuJoCo's own per-substep ``mjd_transitionFD`` Jacobians)."""

import mujoco
import numpy as np
import pytest
import torch

from tests.algos.test_ilqg_arm import ARM_XML
from wnepo.control.mujoco_dynamics import ControlStepModel, known_dynamics, mean_trajectory
from wnepo.envs import make_env

# A free point mass on two slides, no damping and no gravity: a control step of n semi-implicit Euler substeps
# is linear, x' = x + n h v + h² n(n+1)/2 u/m, v' = v + n h u/m.
POINT_MASS_XML = """
<mujoco><option timestep="0.01" gravity="0 0 0"/>
  <worldbody><body>
    <joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
    <geom type="sphere" size="0.05" mass="2"/>
  </body></worldbody>
  <actuator><motor joint="x"/><motor joint="y" gear="0.5"/></actuator>
</mujoco>
"""


def point_mass_jacobians(n, h=0.01, m=2.0, gears=(1.0, 0.5)):
    A = np.eye(4)
    A[0, 2] = A[1, 3] = n * h
    B = np.zeros((4, 2))
    for i, g in enumerate(gears):
        B[i, i] = h * h * n * (n + 1) / 2 * g / m
        B[2 + i, i] = n * h * g / m
    return A, B


@pytest.mark.parametrize("centered", [False, True])
def test_linearisation_is_exact_on_a_linear_system(centered):
    n = 5
    step = ControlStepModel(mujoco.MjModel.from_xml_string(POINT_MASS_XML), n_substeps=n)
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(7, 4)), rng.normal(size=(7, 2))
    A, B, f = step.linearize(X, U, eps=1e-4, centered=centered)
    A_true, B_true = point_mass_jacobians(n)
    np.testing.assert_allclose(A, np.broadcast_to(A_true, A.shape), atol=1e-9)
    np.testing.assert_allclose(B, np.broadcast_to(B_true, B.shape), atol=1e-9)
    np.testing.assert_allclose(f, X @ A_true.T + U @ B_true.T, atol=1e-12)


def test_action_bounds_clip_before_the_step():
    step = ControlStepModel(mujoco.MjModel.from_xml_string(POINT_MASS_XML), 1, action_low=-1.0, action_high=1.0)
    x = np.zeros((1, 4))
    np.testing.assert_allclose(step.step(x, np.array([[5.0, -3.0]])), step.step(x, np.array([[1.0, -1.0]])))
    _, B, _ = step.linearize(x, np.array([[5.0, 0.0]]))
    assert B[0, 2, 0] == 0.0 and B[0, 3, 1] > 0  # saturated: no authority through the clipped action


def _chain_rule_oracle(model, x, u, n_substeps, eps=1e-7):
    """∂x_n/∂(x_0, u) from MuJoCo's own per-substep Jacobians (hinge-only model: tangent = qpos0 coordinates)."""
    data = mujoco.MjData(model)
    nv = model.nv
    data.qpos[:] = x[:nv]
    data.qvel[:] = x[nv:]
    data.ctrl[:] = u
    mujoco.mj_forward(model, data)
    A_total, B_total = np.eye(2 * nv), np.zeros((2 * nv, model.nu))
    A, B = np.zeros((2 * nv, 2 * nv)), np.zeros((2 * nv, model.nu))
    for _ in range(n_substeps):
        mujoco.mjd_transitionFD(model, data, eps, True, A, B, None, None)
        A_total, B_total = A @ A_total, A @ B_total + B
        mujoco.mj_step(model, data)
    return A_total, B_total


def test_whole_step_linearisation_matches_the_chain_rule_oracle():
    model = mujoco.MjModel.from_xml_string(ARM_XML)
    step = ControlStepModel(model, n_substeps=4)
    rng = np.random.default_rng(1)
    X = np.concatenate([rng.uniform(-1, 1, (3, 2)), rng.uniform(-2, 2, (3, 2))], axis=1)
    U = rng.uniform(-1, 1, (3, 2))
    A, B, _ = step.linearize(X, U, eps=1e-6, centered=True)
    for t in range(3):
        A_o, B_o = _chain_rule_oracle(model, X[t], U[t], 4)
        np.testing.assert_allclose(A[t], A_o, atol=1e-6 * max(1.0, np.abs(A_o).max()))
        np.testing.assert_allclose(B[t], B_o, atol=1e-6 * max(1.0, np.abs(B_o).max()))
    A_fwd, _, _ = step.linearize(X, U, eps=1e-6, centered=False)
    assert np.abs(A_fwd - A).max() < 1e-3 * np.abs(A).max()  # forward differences: O(eps) off


def test_control_step_reproduces_the_biped_env():
    env = make_env("biped", seed=0, condition=0, contact_noise=0.0)
    env.reset()
    dm_env = env.base_env._env
    physics = dm_env.physics
    step = ControlStepModel.from_env(env)
    assert (step.dX, step.dU, step.n_substeps) == (24, 6, 40)
    rng = np.random.default_rng(0)
    for _ in range(4):
        x, a = physics.tangent_state(), rng.uniform(-1.2, 1.2, 6)
        dm_env.step(a)
        # the env carries MuJoCo's warm start from step to step, the model starts cold: solver tolerance apart
        np.testing.assert_allclose(step.step(x[None], a[None])[0], physics.tangent_state(), atol=1e-6)
    env.close()


def test_known_dynamics_on_a_linear_system():
    n = 3
    step = ControlStepModel(mujoco.MjModel.from_xml_string(POINT_MASS_XML), n_substeps=n)
    A, B = point_mass_jacobians(n)
    g = torch.Generator().manual_seed(0)
    N, T = 6, 5
    X = torch.zeros(N, T, 4, dtype=torch.float64)
    U = torch.randn(N, T, 2, generator=g, dtype=torch.float64)
    X[:, 0] = torch.randn(N, 4, generator=g, dtype=torch.float64)
    noise = 0.01 * torch.randn(N, T, 4, generator=g, dtype=torch.float64)
    for t in range(T - 1):
        X[:, t + 1] = X[:, t] @ torch.from_numpy(A).T + U[:, t] @ torch.from_numpy(B).T + noise[:, t]
    mask = torch.ones(N, T, dtype=torch.bool)
    mask[0, 3:] = False  # sample 0 "fell" after step 2: its last transitions are left out
    X[0, 3:] = 1e3  # garbage that must not leak into the model
    dyn = known_dynamics(step, X, U, mask, noise_floor=1e-9)
    assert dyn.Fm.shape == (T, 4, 6)
    np.testing.assert_allclose(dyn.Fm[:-1, :, :4].numpy(), np.broadcast_to(A, (T - 1, 4, 4)), atol=1e-8)
    np.testing.assert_allclose(dyn.Fm[:-1, :, 4:].numpy(), np.broadcast_to(B, (T - 1, 4, 2)), atol=1e-8)
    np.testing.assert_allclose(dyn.fv[:-1].numpy(), 0.0, atol=1e-8)  # a linear map has no offset
    assert torch.all(dyn.Fm[-1] == 0)
    # the noise is the residual covariance of the valid transitions (population-scale 1e-4)
    resid = noise[1:, :-1].reshape(-1, 4)
    assert float(dyn.cov[0].diagonal().mean()) == pytest.approx(float(resid.var(0).mean()), rel=0.8)
    torch.testing.assert_close(dyn.x0_mean, X[:, 0].mean(0))


def test_mean_trajectory_holds_the_last_alive_mean():
    X = torch.arange(12, dtype=torch.float64).reshape(2, 3, 2)
    U = torch.ones(2, 3, 1, dtype=torch.float64)
    mask = torch.tensor([[True, True, False], [True, False, False]])
    xm, um = mean_trajectory(X, U, mask)
    torch.testing.assert_close(xm[0], (X[0, 0] + X[1, 0]) / 2)
    torch.testing.assert_close(xm[1], X[0, 1])
    torch.testing.assert_close(xm[2], xm[1])
    with pytest.raises(ValueError, match="no valid sample at t=0"):
        mean_trajectory(X, U, torch.zeros(2, 3, dtype=torch.bool))


def test_shape_errors_name_the_tensors():
    step = ControlStepModel(mujoco.MjModel.from_xml_string(POINT_MASS_XML), 1)
    with pytest.raises(ValueError, match=r"X must be \(T, 4\) and U \(T, 2\)"):
        step.linearize(np.zeros((3, 5)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"dX=4.*dU=2"):
        known_dynamics(step, torch.zeros(2, 3, 6), torch.zeros(2, 3, 2))
