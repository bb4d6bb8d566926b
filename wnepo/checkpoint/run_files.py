"""The append-only files of a run directory, and how a resumed run cuts them back to a checkpoint.

A checkpoint records the byte size of each file below; on resume each is truncated to that size, and a
tracked file that did not exist at the checkpoint is removed, so the rows written after the checkpoint (by
the killed process) are written once more, by the resumed one, and appear exactly once. TensorBoard and
wandb logs cannot be cut: after a resume they may show the points after the checkpoint twice.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> run = Path(tempfile.mkdtemp())
    >>> _ = (run / "curve.csv").write_text("a\\n1\\n")
    >>> sizes = file_sizes(run)
    >>> _ = (run / "curve.csv").open("a").write("2\\n")
    >>> _ = (run / "imitation.csv").write_text("late\\n")
    >>> truncate_to(run, sizes)
    >>> (run / "curve.csv").read_text(), (run / "imitation.csv").exists()
    ('a\\n1\\n', False)
"""

from __future__ import annotations

from pathlib import Path

#: Files (globs relative to the run directory) that a run appends to while it trains.
TRACKED = ("curve.csv", "iterations.csv", "imitation.csv", "ilqg_conditions.csv", "logs/**/*.csv")


def tracked_files(run_dir: Path) -> list[Path]:
    run_dir = Path(run_dir)
    found = {p for pattern in TRACKED for p in run_dir.glob(pattern) if p.is_file()}
    return sorted(found)


def file_sizes(run_dir: Path) -> dict[str, int]:
    """``{relative path: bytes}`` of every tracked file (call after the writers flushed)."""
    run_dir = Path(run_dir)
    return {str(p.relative_to(run_dir)): p.stat().st_size for p in tracked_files(run_dir)}


def truncate_to(run_dir: Path, sizes: dict[str, int]) -> None:
    """Cut each tracked file back to its size in ``sizes``; remove the tracked files not in ``sizes``.

    Raises:
        ValueError: when a file is shorter than at the checkpoint (the run directory is not this run's).
    """
    run_dir = Path(run_dir)
    for path in tracked_files(run_dir):
        rel = str(path.relative_to(run_dir))
        if rel not in sizes:
            path.unlink()
            continue
        size = path.stat().st_size
        if size < sizes[rel]:
            raise ValueError(f"{rel} holds {size} bytes, fewer than the {sizes[rel]} of the checkpoint: "
                             f"this run directory was changed after the checkpoint")
        with path.open("r+b") as f:
            f.truncate(sizes[rel])
    missing = [rel for rel in sizes if not (run_dir / rel).exists()]
    if missing:
        raise ValueError(f"files of the checkpoint are missing from the run directory: {', '.join(missing)}")


__all__ = ["TRACKED", "file_sizes", "truncate_to", "tracked_files"]
