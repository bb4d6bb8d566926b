"""How long ``wnepo-train`` takes to refuse a bad override, against the import of the heavy libraries alone.

Each bad override of the newcomer issue runs ``wnepo-train OVERRIDE`` (its console entry point,
:func:`wnepo.launch.train`) in a fresh interpreter, ``--repeats`` times (median). The baseline, measured in the
same run, is a fresh interpreter that only imports torch, TorchRL and dm_control: what every refusal cost
before the checks came ahead of those imports. The figure to read is ``ratio`` = refusal / baseline (below 1:
the refusal no longer waits for the heavy imports); the seconds are printed too, for a sense of scale on the
machine at hand.

Usage: ``python benchmarks/config_errors.py [--repeats N]``; the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

OVERRIDES = ("algo=nosuch", "env=nosuch", "seed=abc", "buffer.capacity=-1", "nosuchkey=1",
             "hydra/launcher=nosuch", "eval.trials=-3")
ENTRY = "import sys; from wnepo.launch import train; sys.argv = ['wnepo-train', *sys.argv[1:]]; train()"
BASELINE = "import torch, torchrl, dm_control.suite"


def seconds(args: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", *args], capture_output=True, check=False)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    baseline = seconds([BASELINE], args.repeats)
    rows = {override: seconds([ENTRY, override], args.repeats) for override in OVERRIDES}
    print("| override | refusal (s) | ratio to importing torch, TorchRL, dm_control |\n|---|---:|---:|")
    for override, s in rows.items():
        print(f"| `{override}` | {s:.2f} | {s / baseline:.2f} |")
    print(f"| (baseline: the imports alone) | {baseline:.2f} | 1.00 |")
    print(json.dumps({"baseline_s": baseline, "refusal_s": rows, "ratio": {k: v / baseline for k, v in rows.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
