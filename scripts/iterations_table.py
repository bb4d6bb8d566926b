"""Prints a run's ``iterations.csv`` as a Markdown table: controllers and policy per iteration.

    python scripts/iterations_table.py RUN_DIR [RUN_DIR ...]

For the trajectory methods (``ilqg``, ``gps``, ``we_gps``, ``gps_ppo``, ``wnepo``): iteration, phase, cumulative
episodes, the controllers' mean return and distance over the iteration's rollouts, their noise-free return, the
noise-free policy's return and distance (guided methods), KL(p ‖ π), the imitation RMSE after the last epoch (and on
the held-out expert episodes, ``expert.holdout_episodes``) and the cost gap of Algorithm 1 line 10. Columns a run does
not have, or has only empty or NaN values of, are left out.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

COLUMNS = (
    ("iteration", "k", "{:.0f}"),
    ("phase", "phase", "{}"),
    ("episodes", "episodes", "{:.0f}"),
    ("controller_return", "controller return", "{:.2f}"),
    ("controller_distance_m", "controller distance m", "{:.3f}"),
    ("fall_rate", "controller falls", "{:.2f}"),
    ("deterministic_return", "noise-free controller return", "{:.2f}"),
    ("policy_return", "policy return", "{:.2f}"),
    ("policy_distance_m", "policy distance m", "{:.3f}"),
    ("policy_fall_rate", "policy falls", "{:.2f}"),
    ("policy_kl", "KL(p‖π)", "{:.3g}"),
    ("imitation_rmse", "imitation RMSE", "{:.4f}"),
    ("holdout_rmse", "held-out RMSE", "{:.4f}"),
    ("controller_cost_gap", "cost gap", "{:.3g}"),
)


def _format(value: str, fmt: str) -> str:
    if value in ("", None):
        return "–"
    try:
        number = float(value)
    except ValueError:
        return value
    if fmt == "{}":
        return value
    return "–" if not math.isfinite(number) else fmt.format(number)


def _present(value) -> bool:
    """Whether a cell holds something to show: text, or a finite number."""
    if value in ("", None):
        return False
    try:
        return math.isfinite(float(value))
    except ValueError:
        return True


def table(run_dir: Path) -> str:
    """The Markdown table of ``run_dir/iterations.csv``."""
    path = Path(run_dir) / "iterations.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist (is {run_dir} a run of a trajectory method?)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    columns = [c for c in COLUMNS if rows and c[0] in rows[0] and any(_present(r[c[0]]) for r in rows)]
    lines = ["| " + " | ".join(title for _, title, _ in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_format(r[key], fmt) for key, _, fmt in columns) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for run in args.runs:
        try:
            print(f"{run}\n\n{table(run)}\n")
        except FileNotFoundError as err:
            print(err, file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
