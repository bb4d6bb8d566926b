"""A mistake on ``wnepo-train``'s command line is reported before torch, TorchRL or dm_control are imported
(``benchmarks/config_errors.py`` times it); the method-level checks that need them still run after."""

import subprocess
import sys

import pytest

PROBE = """
import sys
from wnepo.launch import train
sys.argv = ["wnepo-train", *sys.argv[1:]]
try:
    train()
except SystemExit as exit:
    heavy = sorted(m for m in ("torch", "torchrl", "dm_control", "mujoco") if m in sys.modules)
    print(f"EXIT {exit.code} HEAVY {','.join(heavy) or '-'}")
"""

#: The newcomer issue's examples: each answered before the heavy imports.
LIGHT = [
    ("algo=nosuch", "algo=nosuch is unknown"),
    ("env=nosuch", "env=nosuch is unknown"),
    ("seed=abc", "seed='abc' has the wrong type"),
    ("buffer.capacity=-1", "buffer.capacity=-1 must be an integer > 0"),
    ("nosuchkey=1", "nosuchkey=1 names no key"),
    ("hydra/launcher=nosuch", "hydra/launcher=nosuch is unknown"),
    ("eval.trials=-3", "eval.trials=-3 must be an integer > 0"),
]


def probe(*overrides):
    proc = subprocess.run([sys.executable, "-c", PROBE, *overrides], capture_output=True, text=True, timeout=300)
    return proc.stdout.strip().splitlines()[-1], proc.stderr


@pytest.mark.parametrize(("override", "message"), LIGHT)
def test_a_bad_override_is_reported_before_the_heavy_imports(override, message):
    last, stderr = probe(override)
    assert last == "EXIT 2 HEAVY -", (last, stderr)
    assert message in stderr and stderr.count("\n") == 1  # one line


def test_a_methods_own_check_still_runs_after_them():
    last, stderr = probe("algo=ppo", "algo.clip_epsilon=-1")
    assert last.startswith("EXIT 2 HEAVY ") and "torch" in last  # the method's module was needed
    assert "algo.clip_epsilon" in stderr
