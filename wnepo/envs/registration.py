"""Registration of the biped domain with dm_control's suite.

dm_control's ``suite.load`` only finds domains in the private dict ``suite._DOMAINS``, built from the modules
that ``suite/__init__.py`` imports, and TorchRL's ``DMControlEnv`` checks names against
``suite.BENCHMARKING + suite.EXTRA``. A pip-installed package cannot edit that file, so we add the domain to
those tables at import time (the maintainers' recipe for a new domain, applied from outside).
"""

from __future__ import annotations

from dm_control import suite

BIPED_DOMAIN = "wnepo_biped"


def register_biped_domain() -> None:
    """Make ``wnepo_biped`` a dm_control suite domain. Idempotent."""
    from wnepo.envs import biped

    if suite._DOMAINS.get(BIPED_DOMAIN) is biped:
        return
    suite._DOMAINS[BIPED_DOMAIN] = biped
    new_tasks = tuple((BIPED_DOMAIN, task) for task in biped.SUITE)
    benchmarking = tuple((BIPED_DOMAIN, task) for task in biped.SUITE.tagged("benchmarking"))
    extra = tuple(t for t in new_tasks if t not in benchmarking)
    suite.ALL_TASKS = suite.ALL_TASKS + new_tasks
    suite.BENCHMARKING = suite.BENCHMARKING + benchmarking
    suite.EXTRA = suite.EXTRA + extra
    suite.TASKS_BY_DOMAIN = {**suite.TASKS_BY_DOMAIN, BIPED_DOMAIN: tuple(task for _, task in new_tasks)}
