"""The methods a report compares: the paper's order, labels and Table 3, and how a run's ``algo`` and
``expert`` name its method."""

from __future__ import annotations

from collections.abc import Iterable

from wnepo.errors import is_number

#: The paper's methods in the order of its Table 3; other algos follow in alphabetical order.
PAPER_ORDER = ("ilqg", "gps", "we_gps", "ppo", "we_ppo", "wnepo", "gps_ppo")
LABELS = {"ilqg": "iLQG", "gps": "GPS", "we_gps": "WE-GPS", "ppo": "PPO", "we_ppo": "WE-PPO", "wnepo": "WNEPO",
          "gps_ppo": "GPS-PPO", "td3": "TD3", "sac": "SAC"}
#: How a method's label names a non-default expert (``results.json``'s ``expert``), the buffer of a method
#: whose buffer is the experiment's variable, or an imitation weighting other than Eq. 25's.
EXPERT_LABELS = {"mpc": "MPC expert", "weighted": "weighted buffer; beyond the paper",
                 "fifo": "FIFO buffer; beyond the paper",
                 "uniform": "least-squares imitation", "clipped": "clipped-precision imitation"}
#: How a method's id names the σ set at the switch to PPO (``algo.switch_std``): ``std0.6``.
SWITCH_STD_TAG = "std"
#: Methods beyond the paper whose report rows are one per buffer (``td3+weighted``, ``td3+fifo``...).
BUFFER_METHODS = ("td3", "sac")
#: The buffer size of the off-policy comparison (``algo.buffer_transitions`` in ``conf/algo/td3.yaml``); a run
#: with another size is a method of its own, its size in the id (``td3+fifo1e6``, MathWorks' buffer).
COMPARISON_BUFFER_TRANSITIONS = 100_000
#: Table 3 of the paper: (distance m, average steps for task completion, convergence episodes); None where
#: the paper writes "Failure" / "Not converged".
PAPER_TABLE3 = {"ilqg": (4.56, 77.9, 1100), "gps": (4.49, 78.0, 1400), "we_gps": (4.51, 78.2, 1300),
                "ppo": (4.83, 75.6, 3700), "we_ppo": (4.91, 72.1, 3300), "wnepo": (4.95, 71.4, 1900),
                "gps_ppo": (2.63, None, None)}


def method_id(algo: str | None, expert: str | None, buffer: str | None = None,
              buffer_transitions: int | None = None, imitation_weights: str | None = None,
              switch_std: float | None = None) -> str | None:
    """The method a run belongs to in the report: its ``algo``, or ``ALGO+EXPERT`` when it ran with another
    expert than the default (``"gps+mpc"`` for ``algo=gps expert=mpc``), so that one report can hold both; for
    the off-policy methods (:data:`BUFFER_METHODS`) ``ALGO+BUFFER`` (``"td3+weighted"``, ``"td3+fifo"``), with
    the buffer's size appended where it is not :data:`COMPARISON_BUFFER_TRANSITIONS` (``"td3+fifo1e6"``). A
    guided run whose imitation is weighted otherwise than Eq. 25 (``algo.badmm.imitation_weights``, any value
    but ``precision``) appends it: ``"gps+mpc+uniform"``, ``"wnepo+clipped"``; so does a σ set at the switch to
    PPO (``algo.switch_std``): ``"wnepo+mpc+uniform+std0.6"``.

    Example:
        >>> method_id("td3", None, "fifo", 1_000_000), method_id("td3", None, "fifo", 100_000)
        ('td3+fifo1e6', 'td3+fifo')
        >>> method_id("gps", "mpc", imitation_weights="uniform"), method_id("gps", "lqr", imitation_weights="precision")
        ('gps+mpc+uniform', 'gps')
    """
    if algo in BUFFER_METHODS and buffer:
        count = _transition_count(buffer_transitions)
        size = "" if count in (None, COMPARISON_BUFFER_TRANSITIONS) else _size_tag(count)
        return f"{algo}+{buffer}{size}"
    if algo is None:
        return algo
    parts = [algo] + ([] if expert in (None, "lqr") else [expert])
    parts += [] if imitation_weights in (None, "precision") else [str(imitation_weights)]
    parts += [f"{SWITCH_STD_TAG}{float(switch_std):g}"] if is_number(switch_std) else []
    return "+".join(parts)


def config_method_id(config) -> str | None:
    """:func:`method_id` of a run's config: a composed ``DictConfig`` or the plain mapping that
    ``.hydra/config.yaml`` holds (``algo.name``, ``expert.name``, ``buffer.kind``, ``algo.buffer_transitions``,
    ``algo.badmm.imitation_weights``, ``algo.switch_std``; any of them may be missing)."""
    algo = config.get("algo") or {}
    return method_id(algo.get("name"), (config.get("expert") or {}).get("name"),
                     (config.get("buffer") or {}).get("kind"), algo.get("buffer_transitions"),
                     (algo.get("badmm") or {}).get("imitation_weights"), algo.get("switch_std"))


def method_order(algos: Iterable[str]) -> list[str]:
    """The paper's Table 3 order, each method's other-expert variants right after it, then any other method
    alphabetically."""
    algos = set(algos)
    ordered = []
    for a in PAPER_ORDER:
        ordered += [a] if a in algos else []
        ordered += sorted(m for m in algos if m.startswith(f"{a}+"))
    return ordered + sorted(algos - set(ordered))


def _transition_count(value) -> int | None:
    """A buffer size as read from ``results.json`` or a saved config (an int, a whole float, or a string such as
    YAML's ``"1e6"``) as an int; None for anything else (missing, boolean, fractional, unparsable)."""
    if value is None or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return int(number) if number.is_integer() and number > 0 else None


def _size_tag(transitions: int) -> str:
    """``1000000 -> "1e6"``; a size that is not one digit times a power of ten stays as it is (``"250000"``)."""
    mantissa, exponent = f"{transitions:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}" if int(mantissa) * 10 ** int(exponent) == transitions else str(transitions)


def label(algo: str) -> str:
    """The method's name in tables and legends: ``"GPS (MPC expert)"``, ``"GPS (MPC expert, least-squares
    imitation)"``, ``"TD3 (FIFO buffer; beyond the paper)"``, ``"TD3 (FIFO buffer of 1e6 transitions; beyond the
    paper)"``."""
    base, _, expert = algo.partition("+")
    name = LABELS.get(base, base)
    for kind, kind_label in (("weighted", "weighted"), ("fifo", "FIFO")):
        if base in BUFFER_METHODS and expert.startswith(kind) and expert != kind:
            return f"{name} ({kind_label} buffer of {expert[len(kind):]} transitions; beyond the paper)"
    qualifiers = [_qualifier(part) for part in expert.split("+")] if expert else []
    return f"{name} ({', '.join(qualifiers)})" if qualifiers else name


def _qualifier(part: str) -> str:
    """One ``+``-part of a method id as the label says it: ``"mpc"`` -> ``"MPC expert"``, ``"std0.6"`` ->
    ``"σ 0.6 at the switch"``."""
    if part in EXPERT_LABELS:
        return EXPERT_LABELS[part]
    if part.startswith(SWITCH_STD_TAG):
        value = part[len(SWITCH_STD_TAG):]
        try:
            float(value)
        except ValueError:
            return part
        return f"σ {value} at the switch"
    return part
