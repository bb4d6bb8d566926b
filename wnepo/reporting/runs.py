"""Reading a sweep's run folders: finding them, and loading each one's ``results.json``, ``curve.csv``,
``walk.csv``, ``iterations.csv`` and ``imitation.csv`` into a :class:`Run` (broken runs say what is wrong)."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wnepo.metrics import time_to_walk_episode
from wnepo.reporting.measures import (
    CONTACT_THRESHOLD_N,
    DEBOUNCE_STEPS,
    Convergence,
    Touchdowns,
    convergence_episode,
    number,
    walk_touchdowns,
)
from wnepo.reporting.methods import config_method_id, method_id
from wnepo.runfiles import IMITATION_FIELDS

REQUIRED_RESULT_KEYS = ("algo", "env", "eval_distance_m_mean", "eval_fall_rate")


def read_csv_rows(path: Path) -> list[dict]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


@dataclass
class Run:
    """One run directory and what the report reads from it.

    ``status`` is ``ok`` or names what makes the run unusable; ``problem`` then says it in one line naming the
    file. ``notes`` are non-fatal (e.g. no ``walk.csv``: the run counts, without a touchdown count).
    """

    path: Path
    name: str
    algo: str | None = None
    env: str | None = None
    seed: int | None = None
    imitation_weights: str | None = None  # the guided methods' algo.badmm.imitation_weights, from the config
    budget_episodes: int | None = None  # budget.episodes, from the config
    status: str = "ok"
    problem: str = ""
    notes: list[str] = field(default_factory=list)
    results: dict = field(default_factory=dict)
    episodes: np.ndarray | None = None
    returns: np.ndarray | None = None
    convergence: Convergence | None = None
    time_to_walk: int | None = None
    touchdowns: Touchdowns | None = None
    walk: list[dict] | None = None
    iterations: list[dict] | None = None
    imitation: list[dict] | None = None
    video: Path | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def fail(self, status: str, problem: str) -> Run:
        self.status, self.problem = status, problem
        return self


def find_run_dirs(root: Path, exclude: Iterable[Path] = ()) -> list[Path]:
    """Every run directory under ``root`` (``root`` itself included): a folder holding ``results.json`` or
    ``.hydra/config.yaml`` (the latter alone: a run that failed or has not finished). Hidden folders, the
    folders of ``exclude`` and the inside of a run are not searched."""
    root = Path(root)
    excluded = {Path(p).resolve() for p in exclude}
    found = []
    stack = [root]
    while stack:
        folder = stack.pop()
        if folder.resolve() in excluded:
            continue
        if (folder / "results.json").is_file() or (folder / ".hydra" / "config.yaml").is_file():
            found.append(folder)
            continue
        stack.extend(sorted((p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")),
                            reverse=True))
    return sorted(found)


def _read_run_config(run: Run) -> None:
    """algo, env and seed from ``.hydra/config.yaml`` (used where ``results.json`` is missing or broken), and
    ``budget.episodes`` (what ended a run made before ``results.json`` had ``stop_reason``)."""
    config_path = run.path / ".hydra" / "config.yaml"
    if not config_path.is_file():
        return
    import yaml

    try:
        config = yaml.safe_load(config_path.read_text()) or {}
        run.imitation_weights = ((config.get("algo") or {}).get("badmm") or {}).get("imitation_weights")
        run.algo = config_method_id(config)
        run.env = (config.get("env") or {}).get("name")
        run.seed = config.get("seed")
        run.budget_episodes = (config.get("budget") or {}).get("episodes")
    except (yaml.YAMLError, AttributeError) as err:
        run.notes.append(f"{config_path.name}: unreadable ({type(err).__name__})")


def load_run(path: Path, root: Path, *, threshold: float = CONTACT_THRESHOLD_N, debounce: int = DEBOUNCE_STEPS,
             curve_source: str | None = None) -> Run:
    """Read one run directory; never raises for a broken run (its ``status`` and ``problem`` say what is wrong).

    Args:
        path: the run directory.
        root: the multirun directory; the run's ``name`` is its path relative to it.
        threshold, debounce: the touchdown counter's settings.
        curve_source: use only the ``curve.csv`` rows of this ``source`` (e.g. ``policy``); None for all.
    """
    path = Path(path)
    name = path.relative_to(root).as_posix() if path != Path(root) else path.name
    run = Run(path=path, name=name)
    _read_run_config(run)

    results_path = path / "results.json"
    if not results_path.is_file():
        return run.fail("missing_results", f"{name}/results.json is missing (the run failed or has not finished)")
    try:
        results = json.loads(results_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        return run.fail("corrupt_results", f"{name}/results.json is not valid JSON ({err})")
    if not isinstance(results, dict):
        return run.fail("corrupt_results", f"{name}/results.json is not a JSON object")
    missing = [k for k in REQUIRED_RESULT_KEYS if k not in results]
    if missing:
        return run.fail("incomplete_results", f"{name}/results.json lacks {', '.join(missing)}")
    fall_rate = results["eval_fall_rate"]  # null where the env has no fall rule (wnepo.envs.has_fall_rule)
    if not isinstance(results["eval_distance_m_mean"], int | float) or not (fall_rate is None
                                                                           or isinstance(fall_rate, int | float)):
        return run.fail("corrupt_results", f"{name}/results.json: eval_distance_m_mean must be a number and "
                                           f"eval_fall_rate a number or null")
    run.results = results
    run.algo = method_id(str(results["algo"]), results.get("expert"), results.get("buffer"),
                         results.get("buffer_capacity_transitions"),
                         results.get("imitation_weights", run.imitation_weights), results.get("switch_std"))
    run.env = str(results["env"])
    run.seed = results.get("seed", run.seed)

    curve_path = path / "curve.csv"
    if not curve_path.is_file():
        return run.fail("missing_curve", f"{name}/curve.csv is missing")
    try:
        rows = read_csv_rows(curve_path)
        _read_time_to_walk(run, rows)
        if rows and curve_source is not None:
            rows = [r for r in rows if r.get("source") == curve_source]
        if not rows:
            raise ValueError("no rows" + (f" of source {curve_source!r}" if curve_source else ""))
        episodes = np.array([int(r["episode"]) for r in rows])
        returns = np.array([float(r["return"]) for r in rows])
    except (KeyError, ValueError, TypeError) as err:
        return run.fail("corrupt_curve", f"{name}/curve.csv is unreadable ({type(err).__name__}: {err})")
    order = np.argsort(episodes, kind="stable")
    run.episodes, run.returns = episodes[order], returns[order]
    run.convergence = convergence_episode(run.episodes, run.returns)

    walk_path = path / "walk.csv"
    if walk_path.is_file():
        try:
            run.walk = read_csv_rows(walk_path)
            run.touchdowns = walk_touchdowns(run.walk, threshold, debounce)
        except (ValueError, TypeError, KeyError) as err:
            run.notes.append(f"{name}/walk.csv: no touchdown count ({err})")
    else:
        run.notes.append(f"{name}/walk.csv is missing: no touchdown count")

    run.iterations = _optional_table(run, "iterations.csv", ("iteration", "controller_return"))
    run.imitation = _optional_table(run, "imitation.csv", IMITATION_FIELDS)
    run.video = next((path / f for f in ("walk.mp4", "walk.gif") if (path / f).is_file()), None)
    return run


def _read_time_to_walk(run: Run, rows: list[dict]) -> None:
    """``time_to_walk_episode`` over every row of ``curve.csv`` (controller rollouts too, as in training); a
    curve without usable ``steps`` / ``distance_m`` leaves it None with a note, the run's other columns stand."""
    if not rows or not {"steps", "distance_m"} <= set(rows[0]):
        return
    try:
        run.time_to_walk = time_to_walk_episode(rows)
    except (ValueError, TypeError) as err:
        run.notes.append(f"{run.name}/curve.csv: no time to walk ({type(err).__name__}: {err})")


def _optional_table(run: Run, filename: str, required: Sequence[str]) -> list[dict] | None:
    """Rows of an optional CSV of the run (None where absent); a file without the required columns is a note."""
    path = run.path / filename
    if not path.is_file():
        return None
    try:
        rows = read_csv_rows(path)
        if rows and not set(required) <= set(rows[0]):
            raise ValueError(f"needs the columns {', '.join(required)}")
        for row in rows:
            for key in required:
                number(row[key])
        return rows
    except (ValueError, TypeError, KeyError) as err:
        run.notes.append(f"{run.name}/{filename} is unreadable and left out ({err})")
        return None
