"""``wnepo-report MULTIRUN_DIR [MULTIRUN_DIR ...] [--out DIR]``: read a sweep's runs, group them by method and
write one report folder per environment (:func:`write_report`: tables, figures, ``summary.json``, the video)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wnepo.reporting.figures import plot_fig4, plot_fig5, plot_fig6, plot_fig7, plot_fig8
from wnepo.reporting.measures import (
    CONTACT_THRESHOLD_N,
    CONVERGENCE_DEFINITION,
    CONVERGENCE_TOLERANCE,
    DEBOUNCE_STEPS,
    MIN_TAIL_FRACTION,
    SMOOTHING_FRACTION,
)
from wnepo.reporting.methods import PAPER_TABLE3, label, method_order
from wnepo.reporting.runs import Run, find_run_dirs, load_run
from wnepo.reporting.stats import (
    FAILURE_FALL_RATE,
    TOUCHDOWN_DEFINITION,
    best_run,
    sample_efficiency,
    summarize_method,
)
from wnepo.reporting.tables import (
    WALK_DEFINITION,
    run_record,
    table_rows,
    write_runs_csv,
    write_table_csv,
    write_table_md,
)
from wnepo.runfiles import folder_part


class ReportError(Exception):
    """A condition that stops the report (exit code 2), e.g. a directory without runs."""


def note_repeated_seeds(by_algo: dict[str, list[Run]]) -> None:
    """Notes on every run whose method has its seed more than once: the report averages them as independent
    seeds, which they are not where they differ in a setting the method's id does not name (the expert's
    weights, the epochs); report such runs from folders of their own."""
    for algo, runs in by_algo.items():
        by_seed: dict = {}
        for run in runs:
            by_seed.setdefault(run.seed, []).append(run)
        for seed, same in by_seed.items():
            if len(same) > 1:
                names = ", ".join(r.name for r in same)
                for run in same:
                    run.notes.append(f"{run.name}: seed {seed} of {algo} appears in {len(same)} runs ({names}), "
                                     f"averaged as if they were different seeds")


def write_report(runs: list[Run], problems: list[Run], out: Path, *, env: str, root_name: str,
                 imitation_iteration: int | None = None) -> dict:
    """Write every file of one environment's report into ``out``; returns ``summary.json``'s content."""
    out.mkdir(parents=True, exist_ok=True)
    by_algo: dict[str, list[Run]] = {}
    for run in runs:
        by_algo.setdefault(run.algo, []).append(run)
    note_repeated_seeds(by_algo)
    methods = [summarize_method(algo, sorted(by_algo[algo], key=lambda r: (str(r.seed), r.name)))
               for algo in method_order(by_algo)]
    best = best_run(runs)
    farthest = max(runs, key=lambda r: r.results["eval_distance_m_mean"])
    if best is not None and best is not farthest:
        farthest.notes.append(f"{farthest.name} walked farthest but has no walk.csv: Figures 6-7 and the video "
                              f"use {best.name}")
    figures = {"fig8.png": plot_fig8(methods, out / "fig8.png"),
               "fig4.png": plot_fig4(methods, out / "fig4.png"),
               "fig5.png": plot_fig5(methods, out / "fig5.png", imitation_iteration),
               "fig6.png": plot_fig6(best, out / "fig6.png"),
               "fig7.png": plot_fig7(best, out / "fig7.png")}
    video = None
    if best is not None and best.video is not None:
        shutil.copy2(best.video, out / best.video.name)
        video = f"{best.video.name} (from {best.name})"

    rows = table_rows(methods)
    efficiency = sample_efficiency(methods)
    write_table_csv(rows, out / "table3.csv")
    write_table_md(rows, out / "table3.md", env=env, root_name=root_name, runs=runs, methods=methods,
                   problems=problems,
                   figures=figures, video=video,
                   efficiency=efficiency if {"wnepo", "ppo"} & set(by_algo) else None)
    write_runs_csv(runs + problems, out / "runs.csv")
    summary = {
        "multirun_dir": root_name, "env": env,
        "definitions": {
            "steps_for_task_completion": TOUCHDOWN_DEFINITION, "contact_threshold_n": CONTACT_THRESHOLD_N,
            "debounce_steps": DEBOUNCE_STEPS, "convergence": CONVERGENCE_DEFINITION,
            "smoothing_fraction": SMOOTHING_FRACTION, "convergence_tolerance": CONVERGENCE_TOLERANCE,
            "min_tail_fraction": MIN_TAIL_FRACTION, "failure_fall_rate": FAILURE_FALL_RATE,
            "time_to_walk": WALK_DEFINITION,
            "std": "sample standard deviation over seeds (n - 1); null for a single seed"},
        "methods": [{"algo": m.algo, "label": label(m.algo), "seeds": [r.seed for r in m.runs],
                     "runs": [r.name for r in m.runs], "distance_m": m.distance.as_dict(),
                     "steps_for_task_completion": m.touchdowns.as_dict(), "steps_cell": m.steps_cell(),
                     "failure": m.failed, "convergence_episodes": m.convergence.as_dict(),
                     "converged_seeds": m.converged, "flat_seeds": m.flat, "convergence_cell": m.convergence_cell(),
                     "fall_rate": m.fall_rate.as_dict(), "effort": m.effort.as_dict(),
                     "eval_return": m.eval_return.as_dict(), "time_to_walk_episodes": m.time_to_walk.as_dict(),
                     "walked_seeds": m.walked, "time_to_walk_cell": m.time_to_walk_cell()} for m in methods],
        "sample_efficiency": efficiency,
        "paper_table3": {algo: {"distance_m": d, "steps_for_task_completion": s, "convergence_episodes": c}
                         for algo, (d, s, c) in PAPER_TABLE3.items()},
        "best_run": None if best is None else {"run": best.name, "algo": best.algo, "seed": best.seed,
                                               "eval_distance_m_mean": best.results["eval_distance_m_mean"]},
        "runs": [{**run_record(r), "convergence": None if r.convergence is None else {
            "episode": r.convergence.episode, "window": r.convergence.window, "final": r.convergence.final,
            "tolerance": r.convergence.tolerance, "tail": r.convergence.tail,
            "required_tail": r.convergence.required_tail}} for r in runs],
        "left_out": [{"run": r.name, "status": r.status, "problem": r.problem} for r in problems],
        "figures": figures, "video": video,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    return summary


def _json_default(value):
    if isinstance(value, np.integer | np.floating):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def build_reports(root: Path | Sequence[Path], out: Path | None = None, *, env: str | None = None,
                  threshold: float = CONTACT_THRESHOLD_N, debounce: int = DEBOUNCE_STEPS,
                  curve_source: str | None = None, imitation_iteration: int | None = None,
                  log=None) -> dict[str, Path]:
    """Find, read and report every run under ``root``; returns ``{env: report folder}``.

    Args:
        root: the multirun directory, or several (one report over all their runs, e.g. two sweeps of the same
            methods with different experts; run names are then ``ROOT_NAME/RUN``).
        out: the report folder (default ``root/report``; required with several roots); with runs of several
            envs, one subfolder per env.
        env: report only this env's runs, into ``out`` itself.
        threshold, debounce: the touchdown counter's settings (:func:`count_touchdowns`).
        curve_source: use only the ``curve.csv`` rows of this source for Figure 8 and convergence.
        imitation_iteration: the iteration Figure 5 shows (default: each run's last).
        log: where the runs left out and the notes are reported (default: stderr).

    Raises:
        ReportError: a ``root`` is not a directory, they hold no run, no valid run, or no run of ``env``; or
            several roots and no ``out``; nothing has been written then.
    """
    log = log if log is not None else sys.stderr
    roots = [Path(root)] if isinstance(root, str | Path) else [Path(r) for r in root]
    if not roots:
        raise ReportError("no multirun directory given")
    for r in roots:
        if not r.is_dir():
            raise ReportError(f"{r} is not a directory")
    if out is None and len(roots) > 1:
        raise ReportError("a report over several multirun directories needs --out")
    out = Path(out) if out is not None else roots[0] / "report"
    runs = []
    for r in roots:
        for d in find_run_dirs(r, exclude=[out]):
            run = load_run(d, r, threshold=threshold, debounce=debounce, curve_source=curve_source)
            if len(roots) > 1:
                run.name = f"{r.name}/{run.name}"
            runs.append(run)
    where = " or ".join(str(r) for r in roots)
    if not runs:
        raise ReportError(f"no runs under {where} (a run is a folder with results.json and .hydra/config.yaml, "
                          f"e.g. multirun/DATE/TIME/ALGO_ENV_sSEED/ from `wnepo-train -m ...`)")
    problems = [r for r in runs if not r.ok]
    for run in problems:
        print(f"wnepo-report: left out: {run.problem}", file=log)
    for run in runs:
        for note in run.notes if run.ok else ():
            print(f"wnepo-report: note: {note}", file=log)
    valid = [r for r in runs if r.ok]
    if not valid:
        raise ReportError(f"none of the {len(runs)} runs under {where} is usable (see above)")
    envs = sorted({r.env for r in valid})
    if env is not None:
        if env not in envs:
            raise ReportError(f"no valid run of env {env!r} under {where}; found: {', '.join(envs)}")
        envs = [env]
    targets = {envs[0]: out} if len(envs) == 1 else {e: out / folder_part(e) for e in envs}
    if len(envs) > 1:
        counts = ", ".join(f"{e}: {sum(r.env == e for r in valid)} runs" for e in envs)
        print(f"wnepo-report: runs of {len(envs)} environments ({counts}); writing one report per environment "
              f"into {', '.join(str(p) for p in targets.values())}", file=log)
    name = " + ".join(r.name for r in roots)
    for env_name, folder in targets.items():
        write_report([r for r in valid if r.env == env_name], [r for r in problems if r.env in (env_name, None)],
                     folder, env=env_name, root_name=name, imitation_iteration=imitation_iteration)
    return targets


def main(argv: list[str] | None = None) -> int:
    """``wnepo-report MULTIRUN_DIR [MULTIRUN_DIR ...] [--out DIR]``: Table 3 and Figures 4-8 of a sweep (or of
    several together), mean ± std over seeds."""
    parser = argparse.ArgumentParser(prog="wnepo-report", description=main.__doc__)
    parser.add_argument("multirun_dir", type=Path, nargs="+",
                        help="a sweep's folder, e.g. multirun/2026-01-01/12-00-00; several: one report over all")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default: MULTIRUN_DIR/report; required with several folders)")
    parser.add_argument("--env", default=None, help="report only the runs of this environment")
    parser.add_argument("--contact-threshold", type=float, default=CONTACT_THRESHOLD_N,
                        help=f"foot contact force (N) above which a foot is on the ground (default "
                             f"{CONTACT_THRESHOLD_N})")
    parser.add_argument("--debounce", type=int, default=DEBOUNCE_STEPS,
                        help=f"control steps a foot's new state must last to count (default {DEBOUNCE_STEPS})")
    parser.add_argument("--curve-source", default=None,
                        help="use only curve.csv rows of this source (e.g. policy) for Figure 8 and convergence")
    parser.add_argument("--imitation-iteration", type=int, default=None,
                        help="the iteration whose imitation epochs Figure 5 shows (default: each run's last)")
    args = parser.parse_args(argv)
    if args.debounce < 1:
        parser.error("--debounce must be >= 1")
    try:
        targets = build_reports(args.multirun_dir, args.out, env=args.env, threshold=args.contact_threshold,
                                debounce=args.debounce, curve_source=args.curve_source,
                                imitation_iteration=args.imitation_iteration)
    except ReportError as err:
        print(f"wnepo-report: {err}", file=sys.stderr)
        return 2
    for folder in targets.values():
        print(folder / "table3.md")
    return 0
