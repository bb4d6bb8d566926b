"""Every figure of the project is drawn here: the report's Figures 4-8 (mean ± std over seeds), the learning
curve of one run (``curve.png``) and :func:`save_figure`, through which every figure is written."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np

from wnepo.reporting.measures import SMOOTHING_FRACTION, moving_mean, number, smoothing_window
from wnepo.reporting.methods import label
from wnepo.reporting.runs import Run, read_csv_rows
from wnepo.reporting.stats import MethodSummary

matplotlib.use("Agg")  # figures are files, never windows

#: Joint order of ``torque_0..5`` in ``walk.csv`` (the biped's actuators).
JOINTS = ("right ankle", "right knee", "right hip", "left ankle", "left knee", "left hip")
#: Figure 6's layout as the paper's: left leg in the left column, right leg in the right, hip/knee/ankle downwards.
FIG6_LAYOUT = ((5, 2), (4, 1), (3, 0))


def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Lay out, write (110 dpi) and close ``fig``; every figure of the project goes through here."""
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _colors(methods: list[str]) -> dict[str, tuple]:
    """A colour per method; a method's variants (``gps+mpc``, ``gps+mpc+uniform``) share its colour and are
    drawn with :func:`_variant_line` and :func:`_variant_marker`)."""
    cmap = _pyplot().get_cmap("tab10")
    bases = list(dict.fromkeys(m.partition("+")[0] for m in methods))
    return {m: cmap(bases.index(m.partition("+")[0]) % 10) for m in methods}


#: The marker of a variant by its last qualifier (``gps+mpc`` squares, ``gps+mpc+uniform`` triangles).
_VARIANT_MARKERS = {"mpc": "s", "uniform": "^", "clipped": "D", "weighted": "s", "fifo": "v"}
_SIZED_BUFFER_MARKERS = {"weighted": "X", "fifo": "P"}
#: The line of a variant by its number of qualifiers: ``gps`` solid, ``gps+mpc`` dotted, ``gps+mpc+uniform``
#: dash-dotted.
_VARIANT_LINES = ("-", ":", "-.")


def _variant_line(method: str) -> str:
    """The line that sets a method's variants apart from it and from each other (by how many qualifiers)."""
    return _VARIANT_LINES[min(method.count("+"), len(_VARIANT_LINES) - 1)]


def _variant_marker(method: str, default: str | None = None) -> str | None:
    """The marker that sets a method's variant apart from it in a figure (by its last qualifier; the
    off-policy buffer sizes, ``td3+fifo1e6``, by the buffer kind)."""
    if "+" not in method:
        return default
    last = method.rsplit("+", 1)[1]
    kind = next((k for k in _VARIANT_MARKERS if last.startswith(k)), None)
    if kind is not None and last != kind:  # a sized buffer: td3+fifo1e6 beside td3+fifo
        return _SIZED_BUFFER_MARKERS.get(kind, "P")
    return _VARIANT_MARKERS.get(kind, "s")


def _placeholder(path: Path, title: str, message: str) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.set_axis_off()
    ax.set_title(title)
    ax.text(0.5, 0.5, message, ha="center", va="center", wrap=True)
    save_figure(fig, path)
    return f"no data: {message}"


def _band(ax, x, curves: list[np.ndarray], color, text: str, linestyle: str = "-", marker: str | None = None) -> None:
    """Mean line and ±std band over the curves (NaN where a curve has no value) on a shared x."""
    import warnings

    stack = np.vstack(curves)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: mean NaN, nothing drawn there
        mean = np.nanmean(stack, axis=0)
        std = np.nanstd(stack, axis=0, ddof=1) if len(curves) > 1 else None
    drawn = ax.__dict__.setdefault("_wnepo_curves", [])  # what this axes shows so far: (x, mean, label)
    twin = next((name for xs, ys, name in drawn
                 if xs.shape == np.shape(x) and np.allclose(xs, x) and np.allclose(ys, mean, equal_nan=True)), None)
    drawn.append((np.asarray(x, dtype=float), mean, text))
    if twin is not None:  # an identical curve would hide under the first: dashed, hollow markers, and say so
        linestyle, marker, text = "--", marker or "o", f"{text} (identical to {twin})"
    ax.plot(x, mean, linestyle, color=color, lw=1.6, label=text, marker=marker, ms=3,
            markerfacecolor="none" if twin is not None else None, markevery=max(1, len(mean) // 25))
    if std is not None:
        std = np.where(np.isfinite(std), std, 0.0)
        ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)


#: Figure 8 puts methods in one panel while their runs' spans are within this factor of the panel's longest; a
#: shorter one opens a panel with an episode axis of its own (the MPC expert's few episodes beside thousands of
#: PPO episodes would otherwise be a strip at episode 0).
FIG8_SPAN_RATIO = 10.0


def _fig8_curves(m: MethodSummary) -> tuple[np.ndarray, list[np.ndarray]]:
    """The smoothed return of each of ``m``'s seeds on a common episode grid (the span every seed covers)."""
    smoothed = [(r.episodes[r.convergence.window - 1:], moving_mean(r.returns, r.convergence.window))
                for r in m.runs]
    lo, hi = max(int(e[0]) for e, _ in smoothed), min(int(e[-1]) for e, _ in smoothed)
    if lo > hi:
        lo, hi = min(int(e[0]) for e, _ in smoothed), max(int(e[-1]) for e, _ in smoothed)
    grid = np.linspace(lo, hi, min(hi - lo + 1, 2000))
    return grid, [np.interp(grid, e, s, left=np.nan, right=np.nan) for e, s in smoothed]


def span_panels(spans: dict[str, float], ratio: float = FIG8_SPAN_RATIO) -> list[list[str]]:
    """Methods grouped into panels, longest spans first: a method joins the current panel while its span is at
    least ``1 / ratio`` of the panel's longest, else it opens the next panel. Within a panel the order of
    ``spans`` is kept."""
    panels: list[list[str]] = []
    longest = 0.0
    for name in sorted(spans, key=lambda n: -spans[n]):
        if not panels or spans[name] * ratio < longest:
            panels.append([])
            longest = spans[name]
        panels[-1].append(name)
    order = list(spans)
    return [sorted(panel, key=order.index) for panel in panels]


def plot_fig8(methods: list[MethodSummary], path: Path) -> str:
    """Return against episodes: per method the smoothed return of each seed on a common episode grid (the span
    every seed covers), mean line and ±std band; methods whose spans differ by more than
    :data:`FIG8_SPAN_RATIO` are drawn in panels of their own (:func:`span_panels`)."""
    plt = _pyplot()
    colors = _colors([m.algo for m in methods])
    series = {m.algo: _fig8_curves(m) for m in methods}
    by_name = {m.algo: m for m in methods}
    panels = span_panels({name: float(grid[-1]) for name, (grid, _) in series.items()})
    rows = max(len(panel) for panel in panels)
    fig, axes = plt.subplots(1, len(panels), figsize=(8 if len(panels) == 1 else 5.5 * len(panels),
                                                      4.8 + (0.22 * rows if len(panels) > 1 else 0)),
                             squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        for name in panel:
            grid, curves = series[name]
            _band(ax, grid, curves, colors[name], f"{label(name)} (n={len(by_name[name].runs)})",
                  _variant_line(name), _variant_marker(name) if len(grid) < 50 else None)
        ax.set_xlabel("training episodes (every interaction, controller rollouts included)")
        ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))  # episodes: a short panel spans a few
        ax.grid(alpha=0.3)
        if len(panels) == 1:
            ax.legend(fontsize="small")
        else:  # under its panel: a long legend would hide a short panel's curves
            ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14))
    axes[0][0].set_ylabel(f"return (moving mean over {SMOOTHING_FRACTION:.0%} of episodes)")
    title = "Figure 8: return during training, mean ± std over seeds"
    if len(panels) > 1:
        fig.suptitle(f"{title} (one episode axis per panel: the runs' lengths differ by more than "
                     f"{FIG8_SPAN_RATIO:.0f}x)")
    else:
        axes[0][0].set_title(title)
    save_figure(fig, path)
    return "written"


def _by_key(rows: list[dict], key: str, value: str) -> dict[float, float]:
    out = {}
    for row in rows:
        x, y = number(row.get(key)), number(row.get(value))
        if math.isfinite(x) and math.isfinite(y):
            out[x] = y
    return out


#: Figure 4's panels: (label, column of the controllers, column of the policy, column of the noise-free controller).
FIG4_PANELS = (("average return", "controller_return", "policy_return", "deterministic_return"),
               ("distance (m)", "controller_distance_m", "policy_distance_m", "deterministic_distance_m"))


@dataclass
class RunSeries:
    """What a figure draws of one method: its label key and runs (a :class:`MethodSummary` is one too)."""

    algo: str
    runs: list[Run]


def _band_of_curves(ax, per_run: list[dict[float, float]], color, text: str, linestyle: str = "-",
                    marker: str | None = None) -> None:
    """:func:`_band` of curves given as ``{x: y}``, on the union of their x (NaN where a curve has none)."""
    grid = np.array(sorted(set().union(*per_run)))
    _band(ax, grid, [np.array([c.get(x, np.nan) for x in grid]) for c in per_run], color, text, linestyle, marker)


def _imitation_curve(run: Run, iteration: float | None) -> dict[float, float]:
    """``{epoch: rmse}`` of ``run``'s imitation at ``iteration`` (empty where it has none)."""
    return _by_key([r for r in run.imitation or [] if number(r["iteration"]) == iteration], "epoch", "rmse")


def plot_fig4(methods: list[MethodSummary | RunSeries], path: Path, title: str | None = None) -> str:
    """Return (top) and distance (bottom) per iteration, mean ± std over seeds: the controllers' training
    rollouts (solid), the policy's noise-free rollouts (dashed) and the controllers' noise-free rollouts
    (dotted), each where ``iterations.csv`` records it."""
    heading = title or "Figure 4: return and distance per iteration, mean ± std over seeds"
    with_iterations = [m for m in methods if any(r.iterations for r in m.runs)]
    if not with_iterations:
        return _placeholder(path, heading, "no run wrote iterations.csv (only methods with controllers do)")
    plt = _pyplot()
    colors = _colors([m.algo for m in methods])
    many = sum(len(m.runs) > 0 for m in with_iterations) > 1
    if many:  # the legend (an entry per method and line kind) gets a column of its own beside the panels
        fig = plt.figure(figsize=(13, 6.4))
        grid = fig.add_gridspec(2, 2, width_ratios=(1.5, 1.0))
        axes = [fig.add_subplot(grid[0, 0])]
        axes.append(fig.add_subplot(grid[1, 0], sharex=axes[0]))
        legend_ax = fig.add_subplot(grid[:, 1])
        legend_ax.set_axis_off()
    else:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6.4), sharex=True)
    drawn = False
    for ax, (ylabel, *columns) in zip(axes, FIG4_PANELS, strict=True):
        for m in with_iterations:
            for column, style, suffix in zip(columns, ("-", "--", ":"),
                                             ("controllers", "policy", "noise-free controllers"), strict=True):
                per_run = [_by_key(r.iterations, "iteration", column) for r in m.runs if r.iterations]
                per_run = [c for c in per_run if c]
                if not per_run:
                    continue
                _band_of_curves(ax, per_run, colors[m.algo], f"{label(m.algo)} {suffix} (n={len(per_run)})", style,
                                _variant_marker(m.algo, "o"))
                drawn = True
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if not drawn:
        plt.close(fig)
        return _placeholder(path, heading, "iterations.csv holds no controller_return values")
    axes[-1].set_xlabel("iteration k")
    axes[-1].xaxis.set_major_locator(plt.MaxNLocator(integer=True))
    axes[0].set_title(heading)
    if many:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.set_size_inches(13, max(6.4, 0.2 * len(labels) + 1.0))
        legend_ax.legend(handles, labels, loc="center left", fontsize="x-small", frameon=False)
    else:
        axes[0].legend(fontsize="small")
    save_figure(fig, path)
    return "written"


def plot_fig5(methods: list[MethodSummary | RunSeries], path: Path, iteration: int | None = None, *,
              every_iteration: bool = False, title: str | None = None) -> str:
    """Imitation RMSE per epoch, mean ± std over seeds: at one iteration (default: each run's last) or, with
    ``every_iteration``, one line per iteration (one run's figure), each named in the legend."""
    which = "the last iteration" if iteration is None else f"iteration {iteration}"
    heading = title or (f"Figure 5: imitation RMSE at {which}, mean ± std over seeds" if not every_iteration
                        else "Figure 5: imitation RMSE per epoch, every iteration")
    with_imitation = [m for m in methods if any(r.imitation for r in m.runs)]
    if not with_imitation:
        return _placeholder(path, heading, "no run wrote imitation.csv (only methods that imitate controllers do)")
    plt = _pyplot()
    colors = _colors([m.algo for m in methods])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    drawn = False
    for m in with_imitation:
        iterations_of = [{i for i in (number(r["iteration"]) for r in run.imitation or []) if math.isfinite(i)}
                         for run in m.runs]
        if every_iteration:  # one series per iteration, every run at that iteration
            chosen_all = sorted(set().union(*iterations_of))
            cmap = plt.get_cmap("viridis")
            series = [([k] * len(m.runs), cmap(j / max(len(chosen_all) - 1, 1)), f"iteration {int(k)}")
                      for j, k in enumerate(chosen_all)]
        else:  # one series, each run at the asked iteration or its last
            chosen = [iteration if iteration is not None else (max(its) if its else None) for its in iterations_of]
            series = [(chosen, colors[m.algo], None)]
        for chosen, color, name in series:
            per_run = [c for c in (_imitation_curve(run, k) for run, k in zip(m.runs, chosen, strict=True)) if c]
            if per_run:
                text = f"{label(m.algo)} {name}" if name else f"{label(m.algo)} (n={len(per_run)})"
                _band_of_curves(ax, per_run, color, text, _variant_line(m.algo), _variant_marker(m.algo, "o"))
                drawn = True
    if not drawn:
        plt.close(fig)
        return _placeholder(path, heading, f"imitation.csv has no rows at {which}")
    ax.set_xlabel("epoch")
    ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
    ax.set_ylabel("RMSE (policy vs controller actions)")
    ax.set_title(heading)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", ncol=2 if every_iteration and len(ax.lines) > 8 else 1)
    save_figure(fig, path)
    return "written"


def write_run_figures(run_dir: Path, method: str, title: str) -> list[Path]:
    """One run's ``fig4.png`` (from its ``iterations.csv``) and ``fig5.png`` (from ``imitation.csv``, every
    iteration), where it wrote those files: the report's Figure 4 and 5 functions over this one run.

    Args:
        run_dir: the run directory.
        method: the method's id (:func:`~wnepo.reporting.methods.method_id`), which names the lines.
        title: the figures' heading (e.g. ``"gps (fitted dynamics), seed 1"``).

    Returns:
        The figures written.
    """
    run_dir = Path(run_dir)
    run = Run(path=run_dir, name=run_dir.name, algo=method)
    written = []
    if (run_dir / "iterations.csv").is_file():
        run.iterations = read_csv_rows(run_dir / "iterations.csv")
        if run.iterations:
            plot_fig4([RunSeries(method, [run])], run_dir / "fig4.png", title=f"Figure 4: {title}")
            written.append(run_dir / "fig4.png")
    if (run_dir / "imitation.csv").is_file():
        run.imitation = read_csv_rows(run_dir / "imitation.csv")
        if run.imitation:
            plot_fig5([RunSeries(method, [run])], run_dir / "fig5.png", every_iteration=True,
                      title=f"Figure 5: {title}")
            written.append(run_dir / "fig5.png")
    return written


def _walk_series(walk: list[dict], column: str) -> np.ndarray:
    return np.array([number(r.get(column)) for r in walk])


def plot_fig6(best: Run | None, path: Path) -> str:
    """The six joint torques over the best run's walk: left leg left column, right leg right; hip, knee, ankle
    from top to bottom."""
    title = "Figure 6: joint torques over one walk"
    if best is None:
        return _placeholder(path, title, "no valid run has a walk.csv")
    if not {f"torque_{i}" for i in range(len(JOINTS))} <= set(best.walk[0]):
        return _placeholder(path, title, f"{best.name}/walk.csv has no torque_0..5 columns")
    plt = _pyplot()
    t = _walk_series(best.walk, "t")
    fig, axes = plt.subplots(3, 2, figsize=(9, 6.5), sharex=True)
    for row, joints in enumerate(FIG6_LAYOUT):
        for col, joint in enumerate(joints):
            ax = axes[row][col]
            ax.plot(t, _walk_series(best.walk, f"torque_{joint}"), lw=1.2)
            ax.set_title(JOINTS[joint], fontsize="medium")
            ax.set_ylabel("torque (N·m)")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{title}: {label(best.algo)} seed {best.seed}, "
                 f"{best.results['eval_distance_m_mean']:.2f} m (best run)")
    save_figure(fig, path)
    return f"written from {best.name}/walk.csv"


def plot_fig7(best: Run | None, path: Path) -> str:
    """Lateral offset y, centre-of-mass height z and forward speed vx over the best run's walk."""
    title = "Figure 7: the robot's state over one walk"
    if best is None:
        return _placeholder(path, title, "no valid run has a walk.csv")
    plt = _pyplot()
    t = _walk_series(best.walk, "t")
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, (column, text) in zip(axes, (("y", "lateral offset y (m)"), ("z", "CoM height z (m)"),
                                         ("vx", "forward speed vx (m/s)")), strict=True):
        ax.plot(t, _walk_series(best.walk, column), lw=1.2)
        ax.set_ylabel(text)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"{title}: {label(best.algo)} seed {best.seed} (best run)")
    save_figure(fig, path)
    return f"written from {best.name}/walk.csv"


def plot_learning_curve(rows: list[dict], path: Path, title: str = "") -> Path:
    """Return, distance walked and episode length per training episode of one run, with the report's moving
    mean (:func:`~wnepo.reporting.measures.smoothing_window` episodes, full windows only).

    Args:
        rows: ``curve.csv`` rows (``episode``, ``return``, ``distance_m``, ``steps``, ``source``).
        path: where the PNG goes.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    episodes = [int(r["episode"]) for r in rows]
    window = smoothing_window(len(rows))
    for ax, key, text in zip(axes, ("return", "distance_m", "steps"), ("return", "distance (m)", "steps"),
                             strict=True):
        values = [float(r[key]) for r in rows]
        for source in sorted({r["source"] for r in rows}):
            xs = [e for e, r in zip(episodes, rows, strict=True) if r["source"] == source]
            ys = [v for v, r in zip(values, rows, strict=True) if r["source"] == source]
            ax.plot(xs, ys, ".", alpha=0.35, label=source)
        if values:
            ax.plot(episodes[window - 1:], moving_mean(values, window), "-", color="black", lw=1.5,
                    label=f"moving mean ({window})")
        ax.set_ylabel(text)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("training episode")
    if title:
        axes[0].set_title(title)
    return save_figure(fig, path)
