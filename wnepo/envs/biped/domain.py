"""dm_control domain entry points of the biped: ``SUITE``, ``walk`` and ``get_model_and_assets``.

Example:
    >>> from wnepo.envs.biped import walk
    >>> env = walk(random=0, contact_noise=0.0)
    >>> env.reset().observation["observation"].shape
    (29,)
"""

from __future__ import annotations

import numbers

from dm_control.rl import control
from dm_control.utils import containers

from wnepo.envs.biped.model import CONTROL_TIMESTEP, PARAMETER_NAMES, get_model_and_assets, make_parameters
from wnepo.envs.biped.physics import Physics
from wnepo.envs.biped.task import TASK_OPTIONS, WalkTask

DEFAULT_TIME_LIMIT = 10.0
"""Tf in seconds: 400 control steps of 0.025 s."""

MODEL_OPTIONS = ("preset",) + PARAMETER_NAMES
"""Keyword options of ``walk`` that shape the model (``preset`` and every ``BipedParameters`` field)."""

SUITE = containers.TaggedTasks()


def _split_options(options: dict) -> tuple[dict, dict]:
    unknown = sorted(set(options) - set(MODEL_OPTIONS) - set(TASK_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown option(s) {unknown} for wnepo_biped/walk; allowed: {sorted(TASK_OPTIONS + MODEL_OPTIONS)}"
        )
    model_options = {k: v for k, v in options.items() if k in MODEL_OPTIONS}
    task_options = {k: v for k, v in options.items() if k in TASK_OPTIONS}
    return model_options, task_options


@SUITE.add("benchmarking")
def walk(time_limit=DEFAULT_TIME_LIMIT, random=None, environment_kwargs=None, **task_options):
    """Returns the biped walking task as a ``control.Environment`` with a 0.025 s control step.

    Args:
        time_limit: Episode length Tf in s (> 0); the episode is truncated (discount 1) after
            ``time_limit/0.025`` steps, and the reward's ``25*Ts/Tf`` uses this value.
        random: A ``numpy.random.RandomState``, an integer seed, or None.
        environment_kwargs: Extra keyword arguments of ``control.Environment``.
        **task_options: ``WalkTask`` options (``contact_noise``, ``normalized_z_reward``, ``condition``,
            ``num_conditions``, ``condition_seed``) and model options (``preset`` in ``PRESETS`` and any
            ``BipedParameters`` field such as ``physics_timestep`` or ``joint_damping``).

    Raises:
        ValueError: for an unknown option name or an invalid value, before anything is simulated.
    """
    if isinstance(time_limit, bool) or not isinstance(time_limit, numbers.Real) or not time_limit > 0:
        raise ValueError(f"time_limit must be a number of seconds > 0, got {time_limit!r}")
    model_options, task_options = _split_options(task_options)
    parameters = make_parameters(**model_options)
    task = WalkTask(parameters, time_limit=time_limit, random=random, **task_options)
    physics = Physics.from_xml_string(*get_model_and_assets(**model_options))
    return control.Environment(
        physics, task, time_limit=time_limit, control_timestep=CONTROL_TIMESTEP, **(environment_kwargs or {})
    )
