"""``wnepo-train``'s console entry point: the command line is checked (:func:`wnepo.overrides.preflight`)
before the training modules, torch and TorchRL among them, are imported, so that a mistake in it is
reported in about a second; then the Hydra app of :mod:`wnepo.train` runs."""

from __future__ import annotations

import sys


def train() -> None:
    """``wnepo-train [OVERRIDES]``: :func:`wnepo.train.main` with its checks ahead of the heavy imports."""
    from wnepo._gl import configure_gl
    from wnepo.overrides import preflight

    configure_gl()
    preflight(sys.argv[1:])
    from wnepo.train import run_app

    run_app()


__all__ = ["train"]
