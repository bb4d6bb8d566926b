"""Plots of a run: the learning curve (return and distance against episodes), from ``curve.csv`` rows."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_learning_curve(rows: list[dict], path: Path, title: str = "") -> Path:
    """Return, distance walked and episode length per training episode, with a moving average.

    Args:
        rows: ``curve.csv`` rows (``episode``, ``return``, ``distance_m``, ``steps``, ``source``).
        path: where the PNG goes.
    """
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    episodes = [int(r["episode"]) for r in rows]
    for ax, key, label in zip(axes, ("return", "distance_m", "steps"), ("return", "distance (m)", "steps"),
                              strict=True):
        values = [float(r[key]) for r in rows]
        for source in sorted({r["source"] for r in rows}):
            xs = [e for e, r in zip(episodes, rows, strict=True) if r["source"] == source]
            ys = [v for v, r in zip(values, rows, strict=True) if r["source"] == source]
            ax.plot(xs, ys, ".", alpha=0.35, label=source)
        window = max(1, len(values) // 20)
        smoothed = [sum(values[max(0, i - window + 1): i + 1]) / len(values[max(0, i - window + 1): i + 1])
                    for i in range(len(values))]
        ax.plot(episodes, smoothed, "-", color="black", lw=1.5, label=f"moving mean ({window})")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("training episode")
    if title:
        axes[0].set_title(title)
    return save_figure(fig, path)


def save_figure(fig, path: Path) -> Path:
    """Lay out, write (110 dpi) and close ``fig``; every figure of the project goes through here."""
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
