"""``WalkTask``: the paper's walking task (section 4.1.1, Eq. 26) as MathWorks' ``rlWalkingBipedRobot`` computes it."""

from __future__ import annotations

import collections
import math
import numbers

import mujoco
import numpy as np
from dm_control.suite import base

from wnepo.biped_reward import EQ26
from wnepo.envs.biped.model import ACTUATED_JOINTS, CONTROL_TIMESTEP, ROOT_BALL, ROOT_SLIDES, BipedParameters
from wnepo.envs.biped.physics import Physics
from wnepo.envs.biped.reset import InitialPose, condition_poses, sample_pose

HEIGHT_NORMALISATION = EQ26.height_normalisation
"""The observation's height error is ``(z - z0)/0.05`` (MathWorks' "Scale Height" gain)."""
FALL_HEIGHT = 0.1
"""A torso centre at or below this height (m) is a fall."""
MAX_LATERAL_DEVIATION = 1.0
"""``|y|`` beyond this (m) ends the episode."""
MAX_TILT = math.pi / 4
"""``|yaw|``, ``|pitch|`` or ``|roll|`` at or beyond this (rad) ends the episode."""
DURATION_REWARD = EQ26.duration_reward
"""Eq. 26's ``25*Ts/Tf``: 25 over a full episode."""
MIN_CONTACT_FRACTION = 0.01
"""Redrawn contact stiffness and damping are clipped to at least this fraction of their nominal values."""

OBSERVATION_NAMES = (
    "torso_y",
    "torso_z_error_normalised",
    "torso_vx",
    "torso_vy",
    "torso_vz",
    "torso_yaw",
    "torso_pitch",
    "torso_roll",
    "torso_wx",
    "torso_wy",
    "torso_wz",
    "right_ankle_angle",
    "right_ankle_rate",
    "right_knee_angle",
    "right_knee_rate",
    "right_hip_angle",
    "right_hip_rate",
    "left_ankle_angle",
    "left_ankle_rate",
    "left_knee_angle",
    "left_knee_rate",
    "left_hip_angle",
    "left_hip_rate",
) + tuple(f"previous_action_{joint}" for joint in ACTUATED_JOINTS)
"""Names of the 29 entries of the ``"observation"`` vector, in order (biped-spec.md section 5.2)."""

TASK_OPTIONS = ("contact_noise", "normalized_z_reward", "condition", "num_conditions", "condition_seed")


class WalkTask(base.Task):
    """Walk forward along the world x axis, upright and on the line y = 0.

    Observation (``get_observation``, all float64 unless stated):
        ``"observation"``: (29,) as named by ``OBSERVATION_NAMES``: torso centre-of-mass y (m),
        ``(z - z0)/0.05``, velocity (m/s, world), ZYX yaw/pitch/roll (rad), angular velocity about the world
        axes (rad/s), then angle (rad) and rate (rad/s) of each hinge in the action order, then the 6
        normalised actions just applied.
        ``"state"``: (24,) simulator state in tangent coordinates, ``Physics.tangent_state()``.
        ``"condition"``: (1,) int64, the pinned condition index or -1.

    Reward (Eq. 26 as MathWorks' Simulink model computes it):
        ``vx - 3*y**2 - 50*(z - z0)**2 + 25*Ts/Tf - 0.02*sum(a**2)``, with ``a`` the clipped action just
        applied, Ts = 0.025 s, Tf the episode's time limit. ``normalized_z_reward=True`` uses
        ``((z - z0)/0.05)**2`` instead, the paper's "normalised z" reading.

    Termination (discount 0): ``z <= 0.1`` m, ``|y| > 1`` m, or ``|yaw|``, ``|pitch|`` or ``|roll| >= pi/4``.

    Reset: a draw of MathWorks' distribution (``reset.sample_pose``) from ``self.random``, or the pinned
    condition's pose, placed with the soles on the floor; then the contact stiffness and damping are redrawn as
    ``nominal*(1 + contact_noise*N(0, 1))`` (one draw each per episode, shared by the 8 spheres, clipped to at
    least 1 % of nominal) from ``self.random``.
    """

    def __init__(
        self,
        parameters: BipedParameters | None = None,
        *,
        time_limit: float = 10.0,
        contact_noise: float = 0.1,
        normalized_z_reward: bool = False,
        condition: int | None = None,
        num_conditions: int = 4,
        condition_seed: int = 0,
        random=None,
    ):
        """Initialises the task.

        Args:
            parameters: Physical parameters (default ``BipedParameters()``): z0, the leg lengths for the IK and
                the nominal contact stiffness and damping.
            time_limit: Tf in s, for the duration reward ``25*Ts/Tf``; must equal the environment's time limit.
            contact_noise: Relative standard deviation of the per-episode contact stiffness and damping; >= 0.
            normalized_z_reward: Use ``(z - z0)/0.05`` in the reward's height term.
            condition: Pin every episode to this initial condition index, or None for the full distribution.
            num_conditions: Size of the fixed set of initial conditions.
            condition_seed: Seed of the ``RandomState`` that draws that set.
            random: A ``RandomState``, a seed, or None (dm_control convention).

        Raises:
            ValueError: for any out-of-range option (one line naming the option and the allowed values).
        """
        self._params = parameters if parameters is not None else BipedParameters()
        if not isinstance(time_limit, numbers.Real) or not time_limit > 0:
            raise ValueError(f"time_limit must be a number of seconds > 0, got {time_limit!r}")
        if not isinstance(contact_noise, numbers.Real) or not contact_noise >= 0:
            raise ValueError(f"contact_noise must be a relative standard deviation >= 0, got {contact_noise!r}")
        if not isinstance(normalized_z_reward, (bool, np.bool_)):
            raise ValueError(f"normalized_z_reward must be True or False, got {normalized_z_reward!r}")
        if isinstance(num_conditions, bool) or not isinstance(num_conditions, numbers.Integral) or num_conditions < 1:
            raise ValueError(f"num_conditions must be an integer >= 1, got {num_conditions!r}")
        if condition is not None and (
            isinstance(condition, bool)
            or not isinstance(condition, numbers.Integral)
            or not 0 <= condition < num_conditions
        ):
            raise ValueError(
                f"condition must be None or an integer in [0, {num_conditions - 1}] "
                f"(num_conditions={num_conditions}), got {condition!r}"
            )
        if isinstance(condition_seed, bool) or not isinstance(condition_seed, numbers.Integral):
            raise ValueError(f"condition_seed must be an integer, got {condition_seed!r}")
        self._time_limit = float(time_limit)
        self._contact_noise = float(contact_noise)
        self._normalized_z_reward = bool(normalized_z_reward)
        self._condition = None if condition is None else int(condition)
        self._num_conditions = int(num_conditions)
        self._condition_seed = int(condition_seed)
        self._conditions = (
            condition_poses(self._params, self._num_conditions, self._condition_seed)
            if self._condition is not None
            else None
        )
        self._z0 = self._params.torso_reference_height
        self._duration_reward = DURATION_REWARD * CONTROL_TIMESTEP / self._time_limit
        self._last_action = np.zeros(len(ACTUATED_JOINTS))
        self._condition_observation = np.array([-1 if condition is None else condition], dtype=np.int64)
        super().__init__(random=random)

    @property
    def parameters(self) -> BipedParameters:
        """The physical parameters the task was built with."""
        return self._params

    @property
    def condition(self) -> int | None:
        """The pinned condition index, or None."""
        return self._condition

    @property
    def initial_conditions(self) -> tuple[InitialPose, ...]:
        """The fixed set of initial poses (``num_conditions`` of them) that ``condition`` indexes."""
        if self._conditions is None:
            self._conditions = condition_poses(self._params, self._num_conditions, self._condition_seed)
        return self._conditions

    @property
    def nominal_torso_height(self) -> float:
        """z0 of Eq. 26, m."""
        return self._z0

    def initialize_episode(self, physics: Physics) -> None:
        """Puts the robot in an initial pose with the soles on the floor and redraws the contact parameters."""
        if self._condition is None:
            pose = sample_pose(self.random, self._params)
        else:
            pose = self.initial_conditions[self._condition]
        self.apply_pose(physics, pose)
        stiffness, damping = self._params.contact_stiffness, self._params.contact_damping
        noise = self.random.normal(size=2) * self._contact_noise
        physics.set_contact_parameters(
            stiffness * max(1.0 + noise[0], MIN_CONTACT_FRACTION),
            damping * max(1.0 + noise[1], MIN_CONTACT_FRACTION),
        )
        self._last_action = np.zeros(len(ACTUATED_JOINTS))
        super().initialize_episode(physics)

    @staticmethod
    def apply_pose(physics: Physics, pose: InitialPose) -> None:
        """Writes ``pose`` into ``physics`` (upright torso at rest but for vx0), lowering it onto the floor."""
        named = physics.named.data
        physics.data.qpos[:] = physics.model.qpos0
        physics.data.qvel[:] = 0.0
        named.qpos[list(ACTUATED_JOINTS)] = pose.joint_angles
        named.qpos[ROOT_BALL] = (1.0, 0.0, 0.0, 0.0)
        named.qvel[ROOT_SLIDES[0]] = pose.forward_velocity
        mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
        named.qpos[ROOT_SLIDES[2]] -= physics.lowest_contact_point()
        mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)

    def before_step(self, action, physics: Physics) -> None:
        """Clips the normalised action to [-1, 1], remembers it and sends it to the motors (3 N*m per unit)."""
        self._last_action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        physics.set_control(self._last_action)

    @property
    def last_action(self) -> np.ndarray:
        """(6,) the clipped normalised action applied in the last step (zeros after a reset)."""
        return self._last_action.copy()

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """Returns ``observation`` (29,), ``state`` (24,) and ``condition`` (1,); see the class docstring."""
        position = physics.torso_position()
        joints = np.empty(12)
        joints[0::2] = physics.joint_angles()
        joints[1::2] = physics.joint_velocities()
        observation = np.concatenate(
            [
                [position[1], (position[2] - self._z0) / HEIGHT_NORMALISATION],
                physics.torso_velocity(),
                physics.torso_yaw_pitch_roll(),
                physics.torso_angular_velocity(),
                joints,
                self._last_action,
            ]
        )
        return collections.OrderedDict(
            observation=observation,
            state=physics.tangent_state(),
            condition=self._condition_observation.copy(),
        )

    def get_reward(self, physics: Physics) -> float:
        """Eq. 26: ``vx - 3*y**2 - 50*z_err**2 + 25*Ts/Tf - 0.02*sum(a**2)``; see the class docstring."""
        position = physics.torso_position()
        height_error = position[2] - self._z0
        if self._normalized_z_reward:
            height_error /= HEIGHT_NORMALISATION
        return float(
            physics.torso_velocity()[0]
            - EQ26.lateral_weight * position[1] ** 2
            - EQ26.height_weight * height_error**2
            + self._duration_reward
            - EQ26.action_weight * np.sum(self._last_action**2)
        )

    def get_termination(self, physics: Physics) -> float | None:
        """0.0 after a fall (too low, too far sideways, or tilted by pi/4), else None."""
        position = physics.torso_position()
        fallen = (
            position[2] <= FALL_HEIGHT
            or abs(position[1]) > MAX_LATERAL_DEVIATION
            or bool(np.any(np.abs(physics.torso_yaw_pitch_roll()) >= MAX_TILT))
        )
        return 0.0 if fallen else None
