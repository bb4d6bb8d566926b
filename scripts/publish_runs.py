"""Copies finished run folders into the repository's results, without what must not be committed.

    python scripts/publish_runs.py RUN_DIR [RUN_DIR ...] --into benchmarks/results/paper_5000 [--force]

Each RUN_DIR must be a finished run (it has ``results.json``, which ``wnepo-train`` writes last): an
unfinished one cannot be carried to another machine anyway, since checkpoints are not committed. The copy
leaves out ``checkpoints/``, every ``*.pt`` (model and buffer state, up to hundreds of MB) and
``.hydra/hydra.yaml`` (Hydra's runtime record: this machine's paths and environment); ``.hydra/config.yaml``
and ``overrides.yaml``, which say how to rerun it, stay. Any text file that still names the repository's
absolute path gets it replaced by the path relative to the repository, so the results speak of the project
alone. An existing destination folder is an error unless ``--force`` replaces it.

Prints one line per run: where it went, its size and how many files were left out.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

#: Names left out wherever they appear in a run folder.
EXCLUDED_DIRS = ("checkpoints",)
EXCLUDED_SUFFIXES = (".pt",)
EXCLUDED_FILES = (Path(".hydra") / "hydra.yaml",)
#: Text files larger than this are copied as they are, without the path scan.
MAX_SCANNED_BYTES = 50 * 2**20


class PublishError(Exception):
    """A run folder that cannot be published, with the reason."""


def is_excluded(relative: Path) -> bool:
    """Whether a path inside a run folder (relative to it) stays out of the published copy."""
    return (any(part in EXCLUDED_DIRS for part in relative.parts[:-1]) or relative.suffix in EXCLUDED_SUFFIXES
            or relative in EXCLUDED_FILES)


def _relativise(path: Path, root: str) -> bool:
    """Replaces ``root/`` (and a bare ``root``) by the relative form in a text file; whether it changed."""
    if path.stat().st_size > MAX_SCANNED_BYTES:
        return False
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return False  # binary (a png): never holds the path as text
    if root not in text:
        return False
    path.write_text(text.replace(root + "/", "").replace(root, "."), encoding="utf-8")
    return True


def publish(run_dir: Path, into: Path, repo_root: Path, force: bool = False) -> tuple[Path, int, int]:
    """Copies one finished run folder to ``into/<its name>``.

    Returns:
        (destination, files copied, files left out).

    Raises:
        PublishError: ``run_dir`` is not a directory, has no ``results.json`` (unfinished), or its destination
            exists and ``force`` is false.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PublishError(f"{run_dir}: not a directory")
    if not (run_dir / "results.json").is_file():
        raise PublishError(f"{run_dir}: no results.json, so the run has not finished (resume it first: "
                           "wnepo-train ... resume=true)")
    destination = Path(into) / run_dir.name
    if destination.exists():
        if not force:
            raise PublishError(f"{destination} exists; pass --force to replace it")
        shutil.rmtree(destination)
    copied = left_out = 0
    root = str(Path(repo_root).resolve())
    for source in sorted(run_dir.rglob("*")):
        if not source.is_file():
            continue
        relative = source.relative_to(run_dir)
        if is_excluded(relative):
            left_out += 1
            continue
        target = destination / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)
        _relativise(target, root)
        copied += 1
    return destination, copied, left_out


def folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run folders (each with results.json)")
    parser.add_argument("--into", type=Path, required=True, help="the results folder to copy them into")
    parser.add_argument("--force", action="store_true", help="replace a destination folder that exists")
    parser.add_argument("--repo-root", type=Path, default=Path.cwd(),
                        help="the path replaced by relative paths in text files (default: the current folder)")
    args = parser.parse_args(argv)
    problems = [f"{run}: no results.json, so the run has not finished" for run in args.runs
                if not (run / "results.json").is_file()]
    if problems:  # refuse the whole batch before copying any of it
        print("\n".join(problems), file=sys.stderr)
        return 2
    args.into.mkdir(parents=True, exist_ok=True)
    for run in args.runs:
        try:
            destination, copied, left_out = publish(run, args.into, args.repo_root, args.force)
        except PublishError as error:
            print(error, file=sys.stderr)
            return 2
        print(f"{destination}: {copied} files, {folder_size(destination) / 2**20:.1f} MiB; "
              f"{left_out} left out (checkpoints, *.pt, .hydra/hydra.yaml)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
