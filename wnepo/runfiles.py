"""The run files that trainers write and the report reads: their columns, and the writer of the controller
methods' ``iterations.csv`` and ``ilqg_conditions.csv``.

Every column tuple here is the schema of one CSV file in a run directory (beside ``curve.csv``, whose columns
are :data:`wnepo.recording.CURVE_FIELDS`):

* ``iterations.csv``: :data:`ITERATIONS_FIELDS` (every method with controllers), then the method's own
  (:data:`ILQG_FIELDS` for ``ilqg``, :data:`GPS_FIELDS` for the guided methods, :data:`MPC_FIELDS` for
  ``expert=mpc``);
* ``ilqg_conditions.csv``: :data:`CONDITION_FIELDS`, one row per iteration and condition;
* ``imitation.csv``: :data:`IMITATION_FIELDS`, one row per epoch of policy imitation.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

from wnepo.recording import open_log


def folder_part(text: str) -> str:
    """``text`` as part of a folder's name (run folders: ``${wnepo.folder:${env.name}}`` in
    ``conf/config.yaml``; a report's folder per env): each character other than a letter, digit, ``_`` or ``.``
    becomes ``_``, so that dm_control's ``walker-walk`` names its folders ``walker_walk``, like its config group
    ``env=walker_walk``."""
    return "".join(c if c.isalnum() or c in "_." else "_" for c in str(text))


#: ``iterations.csv``: one row per controller iteration of a method with controllers; any value may be empty.
ITERATIONS_FIELDS = ("iteration", "episodes", "env_steps", "controller_return", "controller_distance_m",
                     "policy_return", "policy_distance_m", "eta", "kl")
#: ``imitation.csv``: one row per epoch of policy imitation (supervised regression on the controllers' actions).
IMITATION_FIELDS = ("iteration", "epoch", "rmse")

#: Extra columns of ``iterations.csv`` after ``ITERATIONS_FIELDS`` (means over conditions unless stated).
ILQG_FIELDS = (
    "fall_rate", "sample_cost", "sample_reward_cost", "laplace_cost", "predicted_cost", "predicted_improvement",
    "realised_improvement", "sample_improvement", "step_mult", "kl_target", "kl_met", "eta_at_bound", "converged",
    "deterministic_return", "deterministic_distance_m", "deterministic_fell", "rollout_s", "fit_s", "lqr_s",
    "notes",
)
#: Columns of ``ilqg_conditions.csv``.
CONDITION_FIELDS = (
    "iteration", "condition", "return", "distance_m", "steps", "fall_rate", "sample_cost", "sample_reward_cost",
    "laplace_cost", "predicted_cost", "predicted_improvement", "realised_improvement", "sample_improvement",
    "step_mult", "kl_target", "kl", "eta", "kl_met", "eta_at_bound", "converged", "deterministic_return",
    "deterministic_distance_m", "deterministic_fell", "notes",
)

#: Columns of ``iterations.csv`` after ``ITERATIONS_FIELDS`` for the guided methods.
GPS_FIELDS = ("phase", "policy_fall_rate", "policy_kl", "policy_std", "nu_mean", "lambda_norm", "imitation_rmse",
              "imitation_epochs", "holdout_rmse", "controller_cost_gap", "buffer_transitions",
              "buffer_controller_trajectories", "buffer_policy_trajectories", "buffer_score_mean", "buffer_score_min",
              "buffer_score_max", "imitation_s", *ILQG_FIELDS)
#: Columns of ``iterations.csv`` after ``ITERATIONS_FIELDS`` for the MPC expert (means over the conditions).
MPC_FIELDS = ("fall_rate", "shaped_cost", "plain_cost", "steps", "compute_s", "compute_s_per_step", "replans",
              "accepted_share", "substeps_per_step")


def controller_row(entry, recorder) -> dict:
    """The ``iterations.csv`` row of an iteration's controllers: ``ITERATIONS_FIELDS`` and ``ILQG_FIELDS``
    (means over conditions; flags as the share of conditions; the policy columns empty)."""
    row = {
        "iteration": entry.iteration,
        "episodes": recorder.episodes,
        "env_steps": recorder.env_steps,
        "controller_return": entry.mean("returns"),
        "controller_distance_m": entry.mean("distance_m"),
        "policy_return": "",
        "policy_distance_m": "",
        "eta": entry.mean("eta"),
        "kl": entry.mean("kl"),
    }
    for name in ILQG_FIELDS:
        if name in ("rollout_s", "fit_s", "lqr_s"):
            row[name] = getattr(entry, name)
        elif name in ("kl_met", "eta_at_bound", "converged", "deterministic_fell"):
            flags = [getattr(c, name) for c in entry.conditions if getattr(c, name) is not None]
            row[name] = sum(bool(v) for v in flags) / len(flags) if flags else ""
        elif name == "notes":
            row[name] = " | ".join(f"c{c.condition}: {n}" for c in entry.conditions for n in c.notes)
        else:
            row[name] = entry.mean(name)
    return row


class IterationWriter:
    """Writes ``iterations.csv`` (one row per iteration) and ``ilqg_conditions.csv`` (one per iteration and
    condition) as iterations finish, flushed each time, and logs the numeric columns as ``PREFIX/<column>``.

    Args:
        run_dir: the run directory.
        extra_fields: the columns after ``ITERATIONS_FIELDS``.
        logger: a TorchRL logger or None.
        prefix: the logger's scalar prefix (the method's name).
    """

    def __init__(self, run_dir: Path, extra_fields: Sequence[str], *, logger=None, prefix: str = "ilqg",
                 append: bool = False):
        self.run_dir = Path(run_dir)
        self.fields = (*ITERATIONS_FIELDS, *extra_fields)
        self.logger = logger
        self.prefix = prefix
        self.append = append

    def __enter__(self) -> IterationWriter:
        self._f_it, it_header = open_log(self.run_dir / "iterations.csv", self.append)
        self._f_c, c_header = open_log(self.run_dir / "ilqg_conditions.csv", self.append)
        self._it = csv.DictWriter(self._f_it, fieldnames=self.fields, extrasaction="ignore")
        self._c = csv.DictWriter(self._f_c, fieldnames=CONDITION_FIELDS)
        if it_header:
            self._it.writeheader()
        if c_header:
            self._c.writeheader()
        return self

    def __exit__(self, *exc) -> None:
        self._f_it.close()
        self._f_c.close()

    def write(self, entry, row: dict) -> None:
        """One iteration: ``row`` (a dict over ``self.fields``) and the per-condition rows of ``entry``."""
        self._it.writerow(row)
        for c in entry.conditions:
            values = dataclasses.asdict(c)
            values["return"] = values.pop("returns")
            values["notes"] = " | ".join(c.notes)
            self._c.writerow({"iteration": entry.iteration, **{k: values.get(k, "") for k in CONDITION_FIELDS[1:]}})
        self._f_it.flush()
        self._f_c.flush()
        if self.logger is not None:
            for key, value in row.items():
                if key != "iteration" and isinstance(value, int | float) and math.isfinite(value):
                    self.logger.log_scalar(f"{self.prefix}/{key}", float(value), step=entry.iteration)
