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
import re
import shutil
import sys
from pathlib import Path

#: Names left out wherever they appear in a run folder.
EXCLUDED_DIRS = ("checkpoints",)
EXCLUDED_SUFFIXES = (".pt",)
EXCLUDED_FILES = (Path(".hydra") / "hydra.yaml",)
#: Text files larger than this are copied as they are, without the path scan (a warning names them).
MAX_SCANNED_BYTES = 50 * 2**20
#: The repository this script belongs to: the default of ``--repo-root``.
REPO_ROOT = Path(__file__).resolve().parents[1]


class PublishError(Exception):
    """A run folder that cannot be published, with the reason."""


def is_excluded(relative: Path) -> bool:
    """Whether a path inside a run folder (relative to it) stays out of the published copy."""
    return (any(part in EXCLUDED_DIRS for part in relative.parts[:-1]) or relative.suffix in EXCLUDED_SUFFIXES
            or relative in EXCLUDED_FILES)


def root_pattern(roots: list[str]) -> re.Pattern[bytes]:
    """Matches any of ``roots`` (absolute paths) as a whole path component: followed by ``/`` or by a character
    that cannot continue a file name, so ``/repo2`` is left alone where the root is ``/repo``."""
    if any(root in ("", "/") for root in roots):
        raise PublishError("the repository root must be a folder below /, not the file system's root")
    alternatives = b"|".join(re.escape(root.encode()) for root in sorted(set(roots), key=len, reverse=True))
    return re.compile(b"(?:" + alternatives + rb")(/|(?![\w.-]))")


def relativise(path: Path, pattern: re.Pattern[bytes]) -> bool:
    """Rewrites ``ROOT/x`` as ``x`` and a bare ``ROOT`` as ``.`` in one file, byte for byte otherwise (line
    endings and non-UTF-8 bytes kept); whether it changed."""
    data = path.read_bytes()
    new = pattern.sub(lambda m: b"" if m.group(1) == b"/" else b".", data)
    if new == data:
        return False
    path.write_bytes(new)
    return True


def destination_of(run_dir: Path, into: Path, force: bool = False) -> Path:
    """Where :func:`publish` copies ``run_dir``: ``into/<its name>``, checked before anything is copied.

    Raises:
        PublishError: ``run_dir`` is not a directory, has no ``results.json`` (unfinished), has no name of its
            own (the file system's root), overlaps its destination (the one inside the other, which a replace
            would delete), or its destination exists and ``force`` is false.
    """
    run_dir, into = Path(run_dir).resolve(), Path(into).resolve()
    if not run_dir.is_dir():
        raise PublishError(f"{run_dir}: not a directory")
    if not (run_dir / "results.json").is_file():
        raise PublishError(f"{run_dir}: no results.json, so the run has not finished (resume it first: "
                           "wnepo-train ... resume=true)")
    if not run_dir.name:
        raise PublishError(f"{run_dir}: a run folder needs a name")
    destination = into / run_dir.name
    if destination == run_dir or destination.is_relative_to(run_dir) or run_dir.is_relative_to(destination):
        raise PublishError(f"{run_dir}: its destination {destination} overlaps it; publish into another folder")
    if destination.exists() and not force:
        raise PublishError(f"{destination} exists; pass --force to replace it")
    return destination


def publish(run_dir: Path, into: Path, repo_root: Path = REPO_ROOT, force: bool = False) -> tuple[Path, int, int]:
    """Copies one finished run folder to ``into/<its name>``; symbolic links are left out (a link can point at
    weights or outside the run), and so are the :func:`is_excluded` paths.

    Returns:
        (destination, files copied, files and links left out).

    Raises:
        PublishError: as :func:`destination_of`.
    """
    destination = destination_of(run_dir, into, force)
    run_dir = Path(run_dir).resolve()
    if destination.exists():
        shutil.rmtree(destination)
    copied = left_out = 0
    pattern = root_pattern([str(Path(repo_root).absolute()), str(Path(repo_root).resolve())])
    for source in sorted(run_dir.rglob("*")):
        relative = source.relative_to(run_dir)
        if source.is_symlink() or is_excluded(relative):
            left_out += 1
            continue
        if not source.is_file():
            continue
        target = destination / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)
        if target.stat().st_size > MAX_SCANNED_BYTES:
            print(f"warning: {target} is over {MAX_SCANNED_BYTES >> 20} MiB and was not scanned for the "
                  f"repository's absolute path", file=sys.stderr)
        else:
            relativise(target, pattern)
        copied += 1
    return destination, copied, left_out


def folder_size(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run folders (each with results.json)")
    parser.add_argument("--into", type=Path, required=True, help="the results folder to copy them into")
    parser.add_argument("--force", action="store_true", help="replace a destination folder that exists")
    parser.add_argument("--repo-root", type=Path, default=REPO_ROOT,
                        help="the path replaced by relative paths in text files (default: this repository)")
    args = parser.parse_args(argv)
    problems, destinations = [], {}
    for run in args.runs:  # refuse the whole batch before copying any of it
        try:
            destination = destination_of(run, args.into, args.force)
        except PublishError as error:
            problems.append(str(error))
            continue
        if destination in destinations:
            problems.append(f"{run} and {destinations[destination]} have one name, {destination.name}; "
                            f"publish them into different folders")
        destinations[destination] = run
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    args.into.mkdir(parents=True, exist_ok=True)
    for run in args.runs:
        destination, copied, left_out = publish(run, args.into, args.repo_root, args.force)
        shown = destination.relative_to(Path.cwd()) if destination.is_relative_to(Path.cwd()) else destination
        print(f"{shown}: {copied} files, {folder_size(destination) / 2**20:.1f} MiB; "
              f"{left_out} left out (checkpoints, *.pt, .hydra/hydra.yaml, links)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
