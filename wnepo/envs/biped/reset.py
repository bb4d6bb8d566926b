"""Initial-state distribution of the biped: MathWorks' ``walkerResetFcn`` with its 2D leg inverse kinematics.

With probability 1/2 the start is randomised: the left foot is placed ``U(-5, 5)`` cm ahead of its hip and the
right foot mirrored (``-x``), and with a further probability 1/2 the torso gets a forward velocity
``vx0 ~ U(-0.05, 0.05)`` m/s. Otherwise both feet are under the hips and ``vx0 = 0``. In every case the ankles are
18 cm below the hips, the feet flat (``ankle = -(hip + knee)``) and the torso upright (biped-spec.md section 1.8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wnepo.envs.biped.model import BipedParameters

RANDOMISE_PROBABILITY = 0.5
VELOCITY_PROBABILITY = 0.5
FOOT_OFFSET_RANGE = 0.1
"""Width of the uniform forward foot offset, m: ``x = 0.1*(U(0,1) - 0.5)``."""
VELOCITY_RANGE = 0.1
"""Width of the uniform initial forward velocity, m/s: ``vx0 = 0.1*(U(0,1) - 0.5)``."""
MAX_REACH_FRACTION = 0.99
"""Hip-to-ankle reach is capped at this fraction of the straight leg, as in MathWorks' ``legInvKin``."""


@dataclass(frozen=True)
class InitialPose:
    """A draw of the reset distribution.

    Attributes:
        joint_angles: (6,) rad, in the action order [R ankle, R knee, R hip, L ankle, L knee, L hip].
        forward_velocity: Initial torso velocity vx0 along the world x axis, m/s.
    """

    joint_angles: tuple[float, ...]
    forward_velocity: float


def leg_inverse_kinematics(
    foot_forward: float, hip_to_ankle: float, upper_leg: float, lower_leg: float
) -> tuple[float, float, float]:
    """Sagittal-plane IK of one leg with a flat foot.

    The ankle is placed ``foot_forward`` m ahead of and ``hip_to_ankle`` m below the hip. Angles follow the
    model's convention (hinge axis +y): a positive hip swings the leg backward, a positive knee flexes.

    Returns:
        ``(ankle, knee, hip)`` in rad, with ``ankle = -(hip + knee)`` so the sole stays parallel to the floor.
    """
    reach = min(math.hypot(foot_forward, hip_to_ankle), MAX_REACH_FRACTION * (upper_leg + lower_leg))
    cos_knee = (reach**2 - upper_leg**2 - lower_leg**2) / (2 * upper_leg * lower_leg)
    knee = math.acos(max(-1.0, min(1.0, cos_knee)))
    # The leg direction is measured from straight down, positive backward, so a forward foot is negative.
    direction = math.atan2(-foot_forward, hip_to_ankle)
    hip = direction - math.atan2(lower_leg * math.sin(knee), upper_leg + lower_leg * math.cos(knee))
    return (-(hip + knee), knee, hip)


def pose_from_foot_offset(params: BipedParameters, left_forward: float, forward_velocity: float) -> InitialPose:
    """The pose with the left ankle ``left_forward`` m ahead of its hip and the right one mirrored."""
    legs = [
        leg_inverse_kinematics(forward, params.hip_to_ankle_crouch, params.upper_leg_length, params.lower_leg_length)
        for forward in (-left_forward, left_forward)  # right leg first: action order
    ]
    return InitialPose(joint_angles=tuple(legs[0] + legs[1]), forward_velocity=float(forward_velocity))


def nominal_pose(params: BipedParameters) -> InitialPose:
    """The nominal crouch: both ankles 18 cm straight below the hips, at rest."""
    return pose_from_foot_offset(params, 0.0, 0.0)


def sample_pose(random: np.random.RandomState, params: BipedParameters) -> InitialPose:
    """Draws one initial pose from MathWorks' reset distribution using only ``random``."""
    if random.uniform() >= RANDOMISE_PROBABILITY:
        return nominal_pose(params)
    forward_velocity = 0.0
    if random.uniform() < VELOCITY_PROBABILITY:
        forward_velocity = VELOCITY_RANGE * (random.uniform() - 0.5)
    left_forward = FOOT_OFFSET_RANGE * (random.uniform() - 0.5)
    return pose_from_foot_offset(params, left_forward, forward_velocity)


def condition_poses(params: BipedParameters, num_conditions: int, condition_seed: int) -> tuple[InitialPose, ...]:
    """A fixed set of ``num_conditions`` distinct initial poses drawn with ``RandomState(condition_seed)``.

    The reset distribution puts mass 1/2 on the nominal crouch, so independent draws would often repeat it; a
    draw equal to an earlier one is redrawn, which keeps at most one nominal condition in the set. The set
    depends only on the arguments, so every process builds the same one.
    """
    random = np.random.RandomState(condition_seed)
    poses: list[InitialPose] = []
    while len(poses) < num_conditions:
        pose = sample_pose(random, params)
        if pose not in poses:
            poses.append(pose)
    return tuple(poses)
