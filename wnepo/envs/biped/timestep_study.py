"""Measures the biped's stability and speed at candidate physics timesteps (how the default was chosen).

Run ``python -m wnepo.envs.biped.timestep_study [--preset biped] [--episodes 10]``. For each timestep it reports:

* ``nan/warn``: rollouts (zero action for 400 steps, uniform random actions) that hit a NaN or MuJoCo warning;
* ``pen_ratio``: mean contact penetration of a robot held still in the nominal crouch (joint PD hold, contact
  noise 0) divided by the prediction ``(1 - d)*W/(n*K)``; 1 is right;
* ``toggles``: contacts appearing or disappearing per second while standing still (0 means no chatter);
* ``foot_vz_rms``: RMS vertical velocity of the standing feet, m/s (vibration);
* ``max_pen_mm``: deepest penetration seen in the random rollouts, mm;
* ``steps/s``: control steps per CPU second (process time, robust to a busy machine) of a raw dm_control loop
  with random actions;
* with ``--noise-draws N``: over N contact (K, C) draws of the default noise (sigma 0.1), the fraction of standing
  robots whose contacts toggle (``chatter_frac``) and whose penetration is off by more than 1 % (``pen_bad_frac``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from wnepo.envs.biped.domain import walk
from wnepo.envs.biped.model import CONTROL_TIMESTEP, FEET

CANDIDATE_TIMESTEPS = (0.0005, 0.000625, 0.00078125, 0.001, 0.00125, 0.0025)
HOLD_STIFFNESS = 20.0
"""PD gain of the joint hold that keeps the robot still, N*m/rad."""
HOLD_DAMPING = 0.5
"""PD damping of the joint hold, N*m*s/rad (on top of the joints' own damping)."""


def hold_action(physics, target: np.ndarray, max_torque: float) -> np.ndarray:
    """Normalised action of a joint PD controller that holds the hinges at ``target`` (6,) rad."""
    torque = -HOLD_STIFFNESS * (physics.joint_angles() - target) - HOLD_DAMPING * physics.joint_velocities()
    return np.clip(torque / max_torque, -1.0, 1.0)


def _contact_penetrations(physics) -> np.ndarray:
    data = physics.data
    return -np.array([data.contact[i].dist for i in range(data.ncon)])


def standing_metrics(physics_timestep: float, preset: str, **model_options) -> dict[str, float]:
    """Holds the nominal crouch for 2 s; measures penetration, contact toggles and foot vibration in the last 1 s."""
    env = walk(
        preset=preset,
        contact_noise=0.0,
        condition=0,
        num_conditions=1,
        physics_timestep=physics_timestep,
        **model_options,
    )
    env.reset()
    physics, params = env.physics, env.task.parameters
    target = physics.joint_angles()
    settle_steps = round(1.0 / CONTROL_TIMESTEP)
    for _ in range(settle_steps):
        env.step(hold_action(physics, target, params.max_torque))
    substeps = round(CONTROL_TIMESTEP / physics_timestep)
    foot_ids = [physics.model.name2id(foot, "body") for foot in FEET]
    toggles, penetrations, foot_z = 0, [], []
    previous = None
    for _ in range(settle_steps):
        physics.set_control(hold_action(physics, target, params.max_torque))
        for _ in range(substeps):
            physics.step()
            active = frozenset((c.geom1, c.geom2) for c in physics.data.contact[: physics.data.ncon])
            if previous is not None:
                toggles += len(active ^ previous)
            previous = active
            penetrations.append(_contact_penetrations(physics).sum() / 8)
            foot_z.append(physics.data.xipos[foot_ids, 2].copy())
    weight = physics.total_mass() * params.gravity
    predicted = (1 - params.contact_impedance) * weight / (8 * params.contact_stiffness)
    return {
        "pen_ratio": float(np.mean(penetrations) / predicted),
        "toggles": toggles / 1.0,
        "foot_vz_rms": float(np.sqrt(np.mean(np.square(np.diff(foot_z, axis=0) / physics_timestep)))),
    }


def rollout_metrics(physics_timestep: float, preset: str, episodes: int, **model_options) -> dict[str, float]:
    """Zero-action and random-action rollouts: failures (NaN or MuJoCo warning), max penetration, speed."""
    env = walk(preset=preset, random=0, physics_timestep=physics_timestep, **model_options)
    physics = env.physics
    rng = np.random.default_rng(0)
    failures, max_penetration, steps, elapsed = 0, 0.0, 0, 0.0
    for episode in range(episodes + 1):
        zero = episode == 0
        timestep = env.reset()
        start = time.process_time()
        try:
            while not timestep.last():
                action = np.zeros(6) if zero else rng.uniform(-1.0, 1.0, 6)
                timestep = env.step(action)
                steps += 0 if zero else 1
                penetrations = _contact_penetrations(physics)
                if penetrations.size:
                    max_penetration = max(max_penetration, float(penetrations.max()))
                if not np.all(np.isfinite(timestep.observation["observation"])):
                    raise FloatingPointError("NaN in observation")
        except Exception:  # PhysicsError (MuJoCo warning) or NaN: count it and carry on.
            failures += 1
        if not zero:
            elapsed += time.process_time() - start
        if physics.data.warning.number.any():
            failures += 1
    return {"nan/warn": failures, "max_pen_mm": 1e3 * max_penetration, "steps/s": steps / elapsed}


def noise_metrics(physics_timestep: float, preset: str, draws: int, sigma: float = 0.1) -> dict[str, float]:
    """``standing_metrics`` over ``draws`` Gaussian (K, C) draws around the nominal 500 N/m and 50 N*s/m."""
    random = np.random.RandomState(0)
    factors = 1 + sigma * random.normal(size=(draws, 2))
    rows = [
        standing_metrics(physics_timestep, preset, contact_stiffness=500.0 * k, contact_damping=50.0 * c)
        for k, c in factors
    ]
    return {
        "chatter_frac": float(np.mean([row["toggles"] > 0 for row in rows])),
        "pen_bad_frac": float(np.mean([abs(row["pen_ratio"] - 1) > 0.01 for row in rows])),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="biped")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--timesteps", type=float, nargs="*", default=CANDIDATE_TIMESTEPS)
    parser.add_argument("--noise-draws", type=int, default=0)
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a numeric model option, e.g. contact_damping=65 (repeatable)",
    )
    args = parser.parse_args(argv)
    model_options = {name: float(value) for name, value in (item.split("=", 1) for item in args.option)}
    for physics_timestep in args.timesteps:
        row = {"dt": physics_timestep}
        row.update(standing_metrics(physics_timestep, args.preset, **model_options))
        row.update(rollout_metrics(physics_timestep, args.preset, args.episodes, **model_options))
        if args.noise_draws:
            row.update(noise_metrics(physics_timestep, args.preset, args.noise_draws))
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()
