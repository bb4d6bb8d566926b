"""``Physics`` of the biped domain: named readers of the quantities in the observation, reward and termination."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control.mujoco import Physics as _MujocoPhysics

from wnepo.envs.biped.model import ACTUATED_JOINTS, FEET, contact_sphere_names, direct_solref


def yaw_pitch_roll(quaternion: np.ndarray) -> np.ndarray:
    """ZYX Euler angles of a unit quaternion, MathWorks' ``calcAttitude``.

    Args:
        quaternion: (4,) as (w, x, y, z).

    Returns:
        (3,) ``[yaw, pitch, roll]`` in rad; pitch in [-pi/2, pi/2].
    """
    w, x, y, z = (float(v) for v in quaternion)  # scalar math: this runs on every control step
    yaw = math.atan2(2 * (x * y + w * z), w * w + x * x - y * y - z * z)
    pitch = math.asin(max(-1.0, min(1.0, -2 * (x * z - w * y))))
    roll = math.atan2(2 * (y * z + w * x), w * w - x * x - y * y + z * z)
    return np.array([yaw, pitch, roll])


class Physics(_MujocoPhysics):
    """Biped physics with readers in SI units, world frame unless stated otherwise."""

    def _reload_from_data(self, data):
        super()._reload_from_data(data)
        model = self.model.ptr
        joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in ACTUATED_JOINTS]
        self._joint_qpos = np.array([model.jnt_qposadr[i] for i in joint_ids])
        self._joint_dof = np.array([model.jnt_dofadr[i] for i in joint_ids])
        self._torso_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self._foot_body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f) for f in FEET])
        self._sphere_ids = {
            foot: np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in contact_sphere_names(foot)])
            for foot in FEET
        }
        self._linvel_adr = model.sensor_adr[
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "torso_linear_velocity")
        ]
        self._angvel_adr = model.sensor_adr[
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "torso_angular_velocity")
        ]
        self._contact_force = np.zeros(6)

    def torso_position(self) -> np.ndarray:
        """(3,) position of the torso's centre of mass (``xipos``), m."""
        return self.data.xipos[self._torso_id].copy()

    def torso_height(self) -> float:
        """Height z of the torso's centre of mass above the floor, m."""
        return float(self.data.xipos[self._torso_id, 2])

    def torso_velocity(self) -> np.ndarray:
        """(3,) linear velocity of the torso's centre of mass in world axes, m/s."""
        return self.data.sensordata[self._linvel_adr : self._linvel_adr + 3].copy()

    def torso_angular_velocity(self) -> np.ndarray:
        """(3,) angular velocity ``[wx, wy, wz]`` of the torso about the world axes, rad/s."""
        return self.data.sensordata[self._angvel_adr : self._angvel_adr + 3].copy()

    def torso_yaw_pitch_roll(self) -> np.ndarray:
        """(3,) ZYX Euler angles ``[yaw, pitch, roll]`` of the torso, rad."""
        return yaw_pitch_roll(self.data.xquat[self._torso_id])

    def joint_angles(self) -> np.ndarray:
        """(6,) hinge angles in the action order [R ankle, R knee, R hip, L ankle, L knee, L hip], rad."""
        return self.data.qpos[self._joint_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        """(6,) hinge rates in the action order, rad/s."""
        return self.data.qvel[self._joint_dof].copy()

    def total_mass(self) -> float:
        """Mass of the whole robot including the 8 contact spheres, kg."""
        return float(self.model.body_mass.sum())

    def foot_contact_forces(self) -> np.ndarray:
        """(2,) total normal contact force on the [right, left] foot, N (0 when the foot is in the air)."""
        forces = np.zeros(2)
        data, model = self.data, self.model
        for i in range(data.ncon):
            contact = data.contact[i]
            for side, foot in enumerate(FEET):
                if contact.geom1 in self._sphere_ids[foot] or contact.geom2 in self._sphere_ids[foot]:
                    mujoco.mj_contactForce(model.ptr, data.ptr, i, self._contact_force)
                    forces[side] += self._contact_force[0]
        return forces

    def contact_inverse_weight(self) -> np.ndarray:
        """(2,) MuJoCo's diagonal inverse-inertia approximation A of a [right, left] foot contact, 1/kg.

        The floor is the world body, whose weight does not count, so A is ``body_invweight0[foot, 0]``.
        """
        return self.model.body_invweight0[self._foot_body_ids, 0].copy()

    def set_contact_parameters(self, stiffness: float, damping: float) -> None:
        """Makes every contact sphere a spring of ``stiffness`` N/m and a damper of ``damping`` N*s/m."""
        for foot, inverse_weight in zip(FEET, self.contact_inverse_weight(), strict=True):
            self.model.geom_solref[self._sphere_ids[foot]] = direct_solref(stiffness, damping, inverse_weight)

    def contact_parameters(self) -> tuple[float, float]:
        """The ``(stiffness N/m, damping N*s/m)`` of the contact spheres, read back from ``geom_solref``."""
        sphere = self._sphere_ids[FEET[0]][0]
        inverse_weight = self.contact_inverse_weight()[0]
        stiffness, damping = -self.model.geom_solref[sphere] / inverse_weight
        return float(stiffness), float(damping)

    def tangent_state(self) -> np.ndarray:
        """(2*nv,) = (24,) simulator state in tangent coordinates, float64.

        ``[mj_differentiatePos(qpos0 -> qpos), qvel]``: slides and hinges as displacements from ``qpos0``, the
        ball joint as a rotation vector; the layout ``mjd_transitionFD`` and trajectory optimisers work in.
        """
        model = self.model.ptr
        state = np.empty(2 * model.nv)
        mujoco.mj_differentiatePos(model, state[: model.nv], 1.0, model.qpos0, self.data.qpos)
        state[model.nv :] = self.data.qvel
        return state

    def set_tangent_state(self, state: np.ndarray) -> None:
        """Sets ``qpos``/``qvel`` from a ``tangent_state()`` vector (24,) and recomputes derived quantities."""
        model = self.model.ptr
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (2 * model.nv,):
            raise ValueError(f"state must have shape ({2 * model.nv},), got {state.shape}")
        qpos = model.qpos0.copy()
        mujoco.mj_integratePos(model, qpos, state[: model.nv], 1.0)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = state[model.nv :]
        self.forward()

    def lowest_contact_point(self) -> float:
        """Height of the lowest point of any contact sphere, m (uses current ``geom_xpos``)."""
        ids = np.concatenate([self._sphere_ids[f] for f in FEET])
        return float(np.min(self.data.geom_xpos[ids, 2] - self.model.geom_size[ids, 0]))
