"""The MPC expert's walking residuals (``wnepo.control.walking_cost``) and its action-change term.

Oracles: scipy's rotations for SO(3)'s right Jacobian; central finite differences of the cost in the tangent
coordinates for the gradient (exact for a Gauss–Newton gradient wherever the residuals' Jacobians are: every
term at q̇ = 0, the velocity columns everywhere); a hand computation for the action-change term.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from wnepo.control.biped_cost import BipedShaping
from wnepo.control.mpc import MPCExpert, MPCSettings, QuadraticTrackingCost
from wnepo.control.walking_cost import WalkingCost, WalkingResiduals, right_jacobian_so3

ALL_TERMS = WalkingResiduals(height=10.0, balance=5.0, pelvis_feet=1.0, speed=0.6, posture=0.1)


@pytest.fixture(scope="module")
def biped_cost():
    from wnepo.experts.mpc import biped_expert

    return biped_expert("biped", MPCSettings(threads=1), BipedShaping(posture=1.0), walking=ALL_TERMS).cost


def finite_difference_gradient(f, x, eps=1e-6):
    eye = np.eye(x.shape[0])
    return np.array([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in eye])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3), st.lists(st.floats(-1e-3, 1e-3), min_size=3,
                                                                         max_size=3))
def test_right_jacobian_maps_a_small_change_of_the_rotation_vector(theta, delta):
    theta, delta = np.asarray(theta), np.asarray(delta)
    exact = (Rotation.from_rotvec(theta).inv() * Rotation.from_rotvec(theta + delta)).as_rotvec()
    np.testing.assert_allclose(right_jacobian_so3(theta) @ delta, exact, atol=2e-6)


def test_gradient_equals_finite_differences_at_rest(biped_cost):
    rng = np.random.default_rng(0)
    for _ in range(3):
        x = np.zeros(24)
        x[:12] = rng.normal(size=12) * 0.15  # the torso rotated by up to ~0.4 rad: J_r matters
        lx, _ = biped_cost.state_derivatives(x[None])
        fd = finite_difference_gradient(lambda z: float(biped_cost.state(z)), x)
        np.testing.assert_allclose(lx[0], fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


def test_velocity_columns_of_the_gradient_are_exact_in_motion(biped_cost):
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(size=12) * 0.1, rng.normal(size=12) * 0.5])
    lx, lxx = biped_cost.state_derivatives(x[None])
    fd = finite_difference_gradient(lambda z: float(biped_cost.state(z)), x)
    np.testing.assert_allclose(lx[0, 12:], fd[12:], atol=1e-6 * max(1.0, np.abs(fd).max()))
    assert np.linalg.eigvalsh(lxx[0]).min() > -1e-9  # Gauss–Newton: positive semi-definite


def test_the_reference_crouch_has_zero_height_and_posture_residuals(biped_cost):
    ref = np.zeros(12)
    ref[6:12] = biped_cost.posture_target  # the hinges' tangent coordinates are their angles
    import mujoco

    qpos = biped_cost.model.qpos0.copy()
    mujoco.mj_integratePos(biped_cost.model, qpos, ref, 1.0)
    com, feet, _, _ = biped_cost._points(np.concatenate([ref, np.zeros(12)]))
    assert com[2] - feet[2] == pytest.approx(biped_cost.height_target)
    assert 0.1 < biped_cost.height_target < 0.25  # the crouch: hips 18 cm above the ankles
    assert biped_cost.capture_time == pytest.approx(
        np.sqrt(biped_cost.height_target / np.linalg.norm(biped_cost.model.opt.gravity)))


def test_residuals_add_to_the_base_cost_and_leave_the_reward_alone(biped_cost):
    rng = np.random.default_rng(2)
    X = rng.normal(size=(2, 5, 24)) * 0.05
    base = biped_cost.base
    np.testing.assert_allclose(biped_cost.state(X), base.state(X) + biped_cost.residual_state(X))
    np.testing.assert_allclose(biped_cost.reward_state(X), base.reward_state(X))
    assert np.all(biped_cost.residual_state(X) > 0)


@pytest.mark.parametrize("field,value", [("balance", -1.0), ("speed", float("nan")), ("height_target", 0.0),
                                         ("capture_time", -0.1), ("action_change", float("inf"))])
def test_bad_residual_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        WalkingResiduals(**{field: value})


def test_unknown_geom_names_are_refused():
    from wnepo.experts.mpc import biped_expert

    cost = biped_expert("biped", MPCSettings(threads=1), BipedShaping()).cost
    with pytest.raises(ValueError, match="no geom named 'hand'"):
        WalkingCost(cost.model, None, ALL_TERMS, feet=("hand", "left_foot"), root_body="torso",
                    reference_qpos=cost.model.qpos0)


POINT_MASS_XML = """<mujoco><option timestep="0.01" gravity="0 0 0"/><worldbody><body>
  <joint name="s" type="slide" axis="1 0 0"/><geom size="0.1" mass="1"/></body></worldbody>
  <actuator><motor joint="s"/></actuator></mujoco>"""


class _Smooth(QuadraticTrackingCost):
    action_change = 0.5


def test_action_change_term_by_hand_and_its_derivatives():
    import mujoco

    model = mujoco.MjModel.from_xml_string(POINT_MASS_XML)
    expert = MPCExpert(model, _Smooth(np.zeros((2, 2)), np.zeros((1, 1)) + 1e-9, np.zeros(2)),
                       MPCSettings(horizon=3, iterations=1, replan_every=1, threads=1), n_substeps=1)
    U = np.array([[[0.2], [-0.1], [0.4]]])
    X = np.zeros((1, 4, 2))
    # no executed action yet: 0.5 * (0.3² + 0.5²)
    assert expert.plan_cost(X, U)[0] == pytest.approx(0.5 * (0.09 + 0.25), rel=1e-6)
    expert.act_state(np.zeros(2), 0)
    prev = expert.history[-1].action
    assert expert.plan_cost(X, U)[0] == pytest.approx(0.5 * ((0.2 - prev[0]) ** 2 + 0.09 + 0.25), rel=1e-6)
    g, h = expert._action_change_derivatives(U[0])
    fd = finite_difference_gradient(lambda u: float(expert.plan_cost(X, u.reshape(1, 3, 1))[0]), U[0, :, 0])
    np.testing.assert_allclose(g[:, 0], fd, atol=1e-6)
    np.testing.assert_allclose(h, [2.0, 2.0, 1.0])  # 2w per neighbouring pair: u_{-1}, u_0, u_1, u_2


def test_a_free_joint_is_refused_with_the_reason():
    import mujoco

    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="root"><freejoint/><geom name="foot" size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="not free joints"):
        WalkingCost(model, None, ALL_TERMS, feet=("foot", "foot"), root_body="root", reference_qpos=model.qpos0)
