"""The report's tables: Table 3 as rows, ``table3.csv``, ``table3.md`` (with the runs left out, notes,
definitions and the figures' status) and ``runs.csv`` (every run found)."""

from __future__ import annotations

import csv
from pathlib import Path

from wnepo.metrics import WALK_MIN_DISTANCE, WALK_MIN_STEPS, WALK_WINDOW
from wnepo.reporting.measures import CONVERGENCE_DEFINITION
from wnepo.reporting.methods import PAPER_ORDER, PAPER_TABLE3, label, method_order
from wnepo.reporting.runs import Run
from wnepo.reporting.stats import TOUCHDOWN_DEFINITION, MethodSummary

TABLE_COLUMNS = ("method", "label", "source", "seeds", "distance_m_mean", "distance_m_std", "steps_mean",
                 "steps_std", "steps", "convergence_episodes_mean", "convergence_episodes_std", "converged_seeds",
                 "convergence", "time_to_walk_mean", "time_to_walk_std", "walked_seeds", "time_to_walk",
                 "fall_rate_mean", "fall_rate_std", "effort_mean", "effort_std")


def table_rows(methods: list[MethodSummary]) -> list[dict]:
    """Table 3 as rows: per method its measured row, then the paper's row; paper methods without runs get the
    paper's row alone."""
    measured = {m.algo: m for m in methods}
    rows = []
    for algo in method_order(set(measured) | set(PAPER_ORDER)):
        if algo in measured:
            m = measured[algo]
            rows.append({"method": algo, "label": label(algo), "source": "measured", "seeds": len(m.runs),
                         "distance_m_mean": m.distance.mean, "distance_m_std": m.distance.std,
                         "steps_mean": m.touchdowns.mean, "steps_std": m.touchdowns.std, "steps": m.steps_cell(),
                         "convergence_episodes_mean": m.convergence.mean,
                         "convergence_episodes_std": m.convergence.std, "converged_seeds": m.converged,
                         "convergence": m.convergence_cell(), "time_to_walk_mean": m.time_to_walk.mean,
                         "time_to_walk_std": m.time_to_walk.std, "walked_seeds": m.walked,
                         "time_to_walk": m.time_to_walk_cell(), "fall_rate_mean": m.fall_rate.mean,
                         "fall_rate_std": m.fall_rate.std, "effort_mean": m.effort.mean, "effort_std": m.effort.std,
                         "_cells": (m.distance.cell(2), m.steps_cell(), m.convergence_cell(), m.time_to_walk_cell(),
                                    m.fall_rate.cell(2, empty="n/a"), m.effort.cell(1))})
        if algo in PAPER_TABLE3:
            distance, steps, convergence = PAPER_TABLE3[algo]
            rows.append({"method": algo, "label": label(algo), "source": "paper", "distance_m_mean": distance,
                         "steps_mean": steps, "steps": "Failure" if steps is None else f"{steps:.1f}",
                         "convergence_episodes_mean": convergence,
                         "convergence": "Not converged" if convergence is None else f"{convergence}",
                         "_cells": (f"{distance:.2f}", "Failure" if steps is None else f"{steps:.1f}",
                                    "Not converged" if convergence is None else f"{convergence}", "", "", "")})
    return rows


def write_table_csv(rows: list[dict], path: Path) -> None:
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=TABLE_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in TABLE_COLUMNS})


def write_table_md(rows: list[dict], path: Path, *, env: str, root_name: str, runs: list[Run],
                   methods: list[MethodSummary], problems: list[Run], figures: dict[str, str], video: str | None,
                   efficiency: dict | None = None) -> None:
    valid = [r for r in runs if r.ok]
    lines = [f"# Table 3 on `{env}`", "",
             f"From `{root_name}`: {len(valid) + len(problems)} runs found, {len(valid)} used. Measured rows are "
             f"mean ± std over seeds (sample std; a single seed shows no ±); the paper's rows are its Table 3.", "",
             "| Method | Source | Seeds | Distance (m) | Avg. steps for task completion | Convergence episodes "
             "| Time to walk (episodes) | Fall rate | Effort |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        source = "measured" if row["source"] == "measured" else "paper"
        seeds = str(row.get("seeds", ""))
        lines.append(f"| {row['label']} | {source} | {seeds} | " + " | ".join(row["_cells"]) + " |")
    if methods:
        lines += ["", "## What ended each run", ""] + cap_lines(methods)
    if efficiency is not None:
        lines += ["", "## Sample efficiency", "", efficiency_line(efficiency)]
    if problems:
        lines += ["", "## Runs left out", ""]
        lines += [f"- {r.problem}" for r in problems]
    notes = [note for r in valid for note in r.notes]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {note}" for note in notes]
    lines += ["", "## Definitions", "",
              "- **Distance (m)**: `eval_distance_m_mean`, forward displacement of the torso over an evaluation "
              "episode, mean over the run's evaluation trials.",
              f"- **Avg. steps for task completion**: {TOUCHDOWN_DEFINITION}.",
              f"- **Convergence episodes**: {CONVERGENCE_DEFINITION}; episodes count every training interaction, "
              "controller rollouts included.",
              f"- **Time to walk (episodes)**: {WALK_DEFINITION}; mean ± std over the seeds that walked, 'never' "
              "where none did; the paper reports none (its Table 3 has convergence episodes).",
              "- **Fall rate**: `eval_fall_rate`, the fraction of evaluation trials that ended in a fall; n/a where "
              "the env has no fall rule (dm_control's walker never ends an episode early).",
              "- **Effort**: `eval_effort_mean`, Σ_t Σ_i u² over an evaluation episode, normalised actions.",
              "", "## Figures", ""]
    lines += [f"- `{name}`: {status}" for name, status in figures.items()]
    lines.append(f"- video: {video or 'none (the best run has no walk.mp4 / walk.gif)'}")
    Path(path).write_text("\n".join(lines) + "\n")


WALK_DEFINITION = (f"`time_to_walk_episode`, the first training episode at which the mean over the last {WALK_WINDOW} "
                   f"training episodes (every source) lasts at least {WALK_MIN_STEPS} control steps and covers at "
                   f"least {WALK_MIN_DISTANCE:g} m")


def cap_lines(methods: list[MethodSummary]) -> list[str]:
    """One line per method: the key that ended each seed's training (``results.json``'s ``stop_reason``: a
    budget, a wall-clock cap, Algorithm 1 line 10's test, the expert's episodes; 'not recorded' for runs made
    before the key existed, unless the run spent its config's ``budget.episodes``, which only that cap allows)
    and the episodes spent by then, so a capped run is never read as a full one."""
    lines = []
    for method in methods:
        cells = []
        for run in method.runs:
            cells.append(f"seed {run.seed}: {_stop_reason(run)} at episode {run.results.get('episodes')}")
        lines.append(f"- {label(method.algo)}: " + "; ".join(cells))
    return lines


def _stop_reason(run: Run) -> str:
    reason = run.results.get("stop_reason")
    if reason:
        return f"`{reason}`"
    if run.budget_episodes is not None and run.results.get("episodes") == run.budget_episodes:
        return "`budget.episodes` (from its config)"
    return "not recorded"


def efficiency_line(efficiency: dict) -> str:
    """The sample-efficiency ratio of :func:`~wnepo.reporting.stats.sample_efficiency` in one paragraph."""
    method, baseline = label(efficiency["method"]), label(efficiency["baseline"])
    paper = (f"for reference, the paper's ratio of convergence episodes (a different measure: Table 3's column) is "
             f"{efficiency['paper_ratio']:.2f} ({' / '.join(map(str, efficiency['paper_convergence_episodes']))})")
    left_out = "".join(f"; seed {seed} left out: {why}" for seed, why in efficiency["left_out"].items())
    ratio = efficiency["ratio"]
    if ratio["mean"] is None:
        return f"{method}'s time to walk over {baseline}'s: not measurable ({efficiency['reason']}{left_out}); {paper}."
    per_seed = ", ".join(f"seed {seed}: {value:.2f}" for seed, value in efficiency["ratios"].items())
    spread = "" if ratio["std"] is None else f" ± {ratio['std']:.2f}"
    return (f"{method}'s time to walk over {baseline}'s on the seeds where both walked: {ratio['mean']:.2f}{spread} "
            f"(mean ± std of the per-seed ratios over {ratio['n']} seed{'s' * (ratio['n'] > 1)}: {per_seed}); "
            f"ratio of the mean times on those seeds {efficiency['ratio_of_means']:.2f}{left_out}; {paper}.")


RUNS_COLUMNS = ("run", "status", "problem", "algo", "env", "seed", "episodes", "env_steps", "stop_reason",
                "eval_distance_m_mean",
                "eval_fall_rate", "eval_effort_mean", "eval_return_mean", "touchdowns", "touchdowns_right",
                "touchdowns_left", "convergence_episode", "smoothing_window", "time_to_walk_episode", "iterations_csv",
                "imitation_csv", "video", "notes")


def run_record(run: Run) -> dict:
    record = {"run": run.name, "status": run.status, "problem": run.problem, "algo": run.algo, "env": run.env,
              "seed": run.seed, "notes": "; ".join(run.notes)}
    if run.ok:
        record.update({k: run.results.get(k) for k in ("episodes", "env_steps", "stop_reason", "eval_distance_m_mean",
                                                        "eval_fall_rate", "eval_effort_mean", "eval_return_mean")})
        record.update(touchdowns=run.touchdowns.total if run.touchdowns else None,
                      touchdowns_right=run.touchdowns.right if run.touchdowns else None,
                      touchdowns_left=run.touchdowns.left if run.touchdowns else None,
                      convergence_episode=run.convergence.episode, smoothing_window=run.convergence.window,
                      time_to_walk_episode=run.time_to_walk,
                      iterations_csv=run.iterations is not None, imitation_csv=run.imitation is not None,
                      video=run.video.name if run.video else None)
    return record


def write_runs_csv(runs: list[Run], path: Path) -> None:
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RUNS_COLUMNS)
        writer.writeheader()
        for run in runs:
            writer.writerow({k: "" if v is None else v for k, v in run_record(run).items()})
