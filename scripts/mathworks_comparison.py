"""Off-policy runs against MathWorks' five training logs of its biped agents (the off-policy issue).

MathWorks ships five logs of 2000 episodes each (``rlWalkingBipedRobot`` example, DDPG/TD3; the project's notes on
them: ``../shared/reference/mathworks/README.md``). Their measures, and this script's for every finished run
under the given folders (``results.json`` beside ``curve.csv``), grouped by ``algo`` and ``buffer``:

* mean return of the last 250 episodes (MathWorks: 140–216);
* share of the last 250 episodes lasting the full 400 steps (74–96 %);
* first episode lasting 400 steps (895–1720);
* env steps in all (175k–445k), and the run's own 30-trial evaluation (distance, fall rate);
* how old the buffer's data was at the end (``buffer_median_age_episodes`` of ``results.json``, the median age
  of the stored transitions in episodes, :mod:`wnepo.buffers.age`; "–" for runs from before it was recorded).

It prints a Markdown table (one row per run, then one per group: mean over its runs) with MathWorks' range as
the first row, then one JSON line, and with ``--out`` draws the training return (moving mean over ``--window``
episodes; mean ± std band over a group's runs) against episodes, MathWorks' final-return range shaded over its
last 250 episodes and its range of first full episodes marked; where runs logged the buffer's median age at every
iteration (``logs/train/scalars/ALGO/buffer_median_age_episodes.csv``), a second panel draws it.

Usage::

    python scripts/mathworks_comparison.py benchmarks/results/offpolicy --out benchmarks/results/offpolicy/curves.png
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from wnepo.reporting import method_id, moving_mean, read_csv_rows

TAIL = 250
FULL_STEPS = 400
#: MathWorks' five logs (min, max): mean return of the last 250 episodes, share of them lasting 400 steps, the
#: first 400-step episode, env steps in the 2000 episodes.
MATHWORKS = {"tail_return": (140.0, 216.0), "tail_full_share": (0.74, 0.96), "first_full_episode": (895, 1720),
             "env_steps": (175_000, 445_000)}
MATHWORKS_EPISODES = 2000


def find_runs(roots: list[Path]) -> list[Path]:
    return sorted({p.parent for root in roots for p in Path(root).rglob("results.json")
                   if (p.parent / "curve.csv").is_file()})


def measure(run: Path) -> dict:
    """MathWorks' measures of one run, from its ``curve.csv`` and ``results.json``."""
    results = json.loads((run / "results.json").read_text())
    rows = read_csv_rows(run / "curve.csv")
    returns = np.array([float(r["return"]) for r in rows])
    steps = np.array([int(float(r["steps"])) for r in rows])
    full = np.flatnonzero(steps >= FULL_STEPS)
    group = method_id(str(results["algo"]), None, results.get("buffer"), results.get("buffer_capacity_transitions"))
    return {"run": run.name, "group": group, "episodes": len(rows),
            "env_steps": int(results["env_steps"]), "tail_return": float(returns[-TAIL:].mean()),
            "tail_full_share": float((steps[-TAIL:] >= FULL_STEPS).mean()),
            "first_full_episode": int(full[0]) + 1 if full.size else None,
            "eval_distance_m": float(results["eval_distance_m_mean"]), "eval_fall_rate": results["eval_fall_rate"],
            "buffer_median_age": results.get("buffer_median_age_episodes"), "returns": returns,
            "age_curve": _age_curve(run / "logs" / "train" / "scalars" / str(results["algo"]))}


def _age_curve(folder: Path) -> np.ndarray | None:
    """``(n, 2)`` rows of (episode, median buffer age) logged by the run, or None."""
    path = folder / "buffer_median_age_episodes.csv"
    if not path.is_file():
        return None
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    return rows if rows.size else None


def group_row(members: list[dict]) -> dict:
    """A group's row: means over its runs (the first full episode over the runs that had one)."""
    firsts = [m["first_full_episode"] for m in members if m["first_full_episode"] is not None]
    falls = [m["eval_fall_rate"] for m in members if m["eval_fall_rate"] is not None]
    return {"run": f"{members[0]['group']} ({len(members)} run{'s' * (len(members) > 1)})",
            "group": members[0]["group"], "episodes": statistics.fmean(m["episodes"] for m in members),
            "env_steps": statistics.fmean(m["env_steps"] for m in members),
            "tail_return": statistics.fmean(m["tail_return"] for m in members),
            "tail_full_share": statistics.fmean(m["tail_full_share"] for m in members),
            "first_full_episode": statistics.fmean(firsts) if firsts else None,
            "never_full": len(members) - len(firsts),
            "eval_distance_m": statistics.fmean(m["eval_distance_m"] for m in members),
            "eval_fall_rate": statistics.fmean(falls) if falls else None,
            "buffer_median_age": statistics.fmean(ages) if (ages := [m["buffer_median_age"] for m in members
                                                                      if m["buffer_median_age"] is not None])
            else None}


def format_table(runs: list[dict], groups: list[dict]) -> str:
    lo, hi = MATHWORKS["tail_return"], MATHWORKS["tail_full_share"]
    first, steps = MATHWORKS["first_full_episode"], MATHWORKS["env_steps"]
    lines = ["| run | episodes | env steps | return, last 250 | share of the last 250 lasting 400 steps | first "
             "400-step episode | evaluated distance (30 trials) | fall rate | buffer's median age at the end "
             "(episodes) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
             f"| MathWorks' five logs | {MATHWORKS_EPISODES} | {steps[0]:,}–{steps[1]:,} | {lo[0]:.0f}–{lo[1]:.0f} | "
             f"{hi[0]:.0%}–{hi[1]:.0%} | {first[0]}–{first[1]} | – | – | – |"]
    for row in [*runs, *groups]:
        first_full = "never" if row["first_full_episode"] is None else f"{row['first_full_episode']:.0f}"
        if row.get("never_full") and row["first_full_episode"] is not None:
            first_full += f" ({row['never_full']} never)"
        fall = "n/a" if row["eval_fall_rate"] is None else f"{row['eval_fall_rate']:.2f}"
        age = "–" if row["buffer_median_age"] is None else f"{row['buffer_median_age']:.0f}"
        lines.append(f"| {row['run']} | {row['episodes']:.0f} | {row['env_steps']:,.0f} | {row['tail_return']:.1f} | "
                     f"{row['tail_full_share']:.0%} | {first_full} | {row['eval_distance_m']:.2f} m | {fall} | {age} |")
    return "\n".join(lines)


def plot(groups: dict[str, list[dict]], window: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_age = any(m["age_curve"] is not None for members in groups.values() for m in members)
    fig, axes = plt.subplots(2 if with_age else 1, 1, figsize=(8, 7.5 if with_age else 4.5), sharex=True,
                             constrained_layout=True, squeeze=False, height_ratios=[2, 1] if with_age else None)
    ax = axes[0, 0]
    lo, hi = MATHWORKS["tail_return"]
    ax.fill_between([MATHWORKS_EPISODES - TAIL, MATHWORKS_EPISODES], lo, hi, color="grey", alpha=0.25,
                    label=f"MathWorks: mean return of the last {TAIL} episodes, five logs")
    ax.axvspan(*MATHWORKS["first_full_episode"], color="grey", alpha=0.08,
               label="MathWorks: first 400-step episode, five logs")
    colors = plt.cm.tab10(np.arange(len(groups)))
    for color, (name, members) in zip(colors, groups.items(), strict=False):
        length = min(len(m["returns"]) for m in members)
        if length < window:
            continue
        curves = np.stack([moving_mean(m["returns"][:length], window) for m in members])
        x = np.arange(window, length + 1)
        mean = curves.mean(axis=0)
        ax.plot(x, mean, color=color, label=f"{name} ({len(members)} run{'s' * (len(members) > 1)})")
        if len(members) > 1:
            std = curves.std(axis=0)
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
    if with_age:
        age_ax = axes[1, 0]
        for color, (name, members) in zip(colors, groups.items(), strict=False):
            for k, m in enumerate(m for m in members if m["age_curve"] is not None):
                age_ax.plot(m["age_curve"][:, 0], m["age_curve"][:, 1], color=color, linewidth=1,
                            label=name if k == 0 else None)
        age_ax.set_ylabel("buffer: median age of\nthe stored transitions (episodes)")
        age_ax.grid(alpha=0.3)
        age_ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("training episode")
    ax.set_ylabel(f"training return (moving mean over {window} episodes)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="+", type=Path)
    parser.add_argument("--window", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None, help="PNG of the curves (default: none)")
    args = parser.parse_args(argv)
    if args.window < 1:
        parser.error(f"--window must be >= 1, got {args.window}")
    runs = [measure(run) for run in find_runs(args.roots)]
    if not runs:
        print(f"mathworks_comparison: no finished run (results.json and curve.csv) under {args.roots}",
              file=sys.stderr)
        raise SystemExit(2)
    groups: dict[str, list[dict]] = {}
    for run in runs:
        groups.setdefault(run["group"], []).append(run)
    groups = dict(sorted(groups.items()))
    rows = [group_row(members) for members in groups.values()]
    print(format_table(runs, rows))
    if args.out is not None:
        plot(groups, args.window, args.out)
    summary = {row["group"]: {k: v for k, v in row.items() if k not in ("run", "group")} for row in rows}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
