"""Structured configs: the dataclass each config group must match, checked before anything is built.

The run-level groups (``budget``, ``eval``, ``collector``, ``checkpoint``, ``faults``, ``debug``, ``logger``,
``env`` and the top-level keys) are written out below. The method-level groups (``algo``, ``buffer``, ``expert``,
``control``) have one option per file in ``conf/``, each with its own keys; their dataclass is derived from
the option's packaged defaults (a field per key, typed by its default value; nested blocks become nested
dataclasses), so the YAML stays the one place where a key and its default are written, and a key that is
not there, or a value of the wrong type, is refused. Keys that may be null although their default is not
are listed in :data:`NULLABLE`. Ranges and cross-key rules are checked after the types, by
:func:`wnepo.validation.validate_config` and each method's ``validate_config``.

:func:`check_config` raises :class:`wnepo.errors.ConfigError` with one line that names the key, the bad value
and what is allowed.

Example:
    >>> from hydra import compose, initialize_config_module
    >>> with initialize_config_module("wnepo.conf", version_base="1.3"):
    ...     cfg = compose("config", overrides=["algo=ppo", "algo.epochs=ten"])
    >>> try:
    ...     check_config(cfg)
    ... except ValueError as err:
    ...     print(err)
    algo.epochs='ten' has the wrong type: expected int (algo=ppo's default is 10)
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from wnepo.errors import ConfigError, is_int, is_number


@dataclass
class BudgetConfig:
    episodes: int = 5000
    env_steps: int | None = 50000


@dataclass
class EvalConfig:
    trials: int = 30
    seed_offset: int = 100000


@dataclass
class RayCollectorConfig:
    init: dict[str, Any] = field(default_factory=lambda: {"address": None})
    num_cpus: float = 1
    num_gpus: float = 0


@dataclass
class CollectorConfig:
    backend: str = "local"
    num_workers: int = 1
    frames_per_batch: int = 400
    fast: bool = True
    ray: RayCollectorConfig = field(default_factory=RayCollectorConfig)


@dataclass
class CheckpointConfig:
    every: int = 10
    keep: int = 2


@dataclass
class FaultsConfig:
    max_consecutive: int = 10


@dataclass
class DebugConfig:
    sigkill_at_episode: int | None = None


@dataclass
class LoggerConfig:
    backend: str = "csv"
    project: str | None = None  # wandb only
    offline: bool | None = None  # wandb only


@dataclass
class EnvConfig:
    name: str = "biped"
    options: dict[str, Any] = field(default_factory=dict)  # checked by building the env (wnepo.envs.make_env)


@dataclass
class RunConfig:
    """The top level; ``algo``, ``buffer``, ``expert`` and ``control`` are checked against their option."""

    env: EnvConfig = field(default_factory=EnvConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    debug: DebugConfig = field(default_factory=DebugConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    algo: Any = None
    buffer: Any = None
    expert: Any = None
    control: Any = None
    seed: int = 0
    device: str = "cpu"
    deterministic: bool = False
    resume: Any = False  # true, false or a run directory (wnepo.train.resume_directory)
    progress: bool = True
    video: bool = True


#: ``group.key`` paths that may be set to null although the packaged default is a value.
NULLABLE = frozenset({
    "algo.iterations", "algo.time_limit_s", "algo.torch_threads", "algo.max_grad_norm", "algo.entropy_coeff",
    "algo.max_imitation_fraction", "buffer.max_transitions", "expert.planner_substeps",
})

#: The groups whose schema is derived from the chosen option's defaults, and the key that names the option.
DERIVED_GROUPS = {"algo": "name", "buffer": "kind", "expert": "name", "control": None}


def check_config(cfg: DictConfig) -> None:
    """Check ``cfg`` against :class:`RunConfig` and the derived schemas of its options (module docstring).

    Raises:
        wnepo.errors.ConfigError: one line naming the key, the bad value and what is allowed.
    """
    container = OmegaConf.to_container(cfg, resolve=True)
    run_level = {k: v for k, v in container.items() if k not in DERIVED_GROUPS}
    _check(RunConfig, run_level, "", "the run config")
    for group, name_key in DERIVED_GROUPS.items():
        if container.get(group) is None:
            continue
        option = container[group].get(name_key) if name_key else None
        schema = derived_schema(group, option)
        if schema is not None:
            where = f"{group}={option}" if option else f"{group}"
            values = container[group]
            if group == "algo":
                values = {k: v for k, v in values.items() if k not in ignored_network_keys(option, values)}
            _check(schema, values, f"{group}.", where)


def ignored_network_keys(option: str | None, values: dict) -> set[str]:
    """Keys of ``values`` that the network methods have (``algo=ppo``'s) and method ``option`` has not, when it
    has no network (``algo=ilqg``): accepted and unused, so that one experiment sets the network settings of a
    whole sweep (``+experiment=paper``'s learning rates). A typo of one of them is still refused."""
    own = derived_schema("algo", option)
    if own is None or "actor" in {f.name for f in dataclasses.fields(own)}:
        return set()
    network = {f.name for f in dataclasses.fields(derived_schema("algo", "ppo"))}
    return {k for k in values if k in network and k not in {f.name for f in dataclasses.fields(own)}}


def _check(schema: type, values: dict, prefix: str, where: str) -> None:
    """Merge ``values`` into the structured ``schema``; the first error as one line."""
    names = {f.name: f for f in dataclasses.fields(schema)}
    for name, f in names.items():
        if name not in values and f.default is not None:  # a None default marks a key that may be absent
            raise _error(f"{prefix}{name} is missing from {where} (deleted with ~{prefix}{name}?); it must be set")
    for key, value in values.items():
        if key not in names:
            raise _error(f"{prefix}{key}={value!r} is not a key of {where}; {valid_keys(key, sorted(names))}")
        nested = _dataclass_of(names[key].type, schema)
        if nested is not None and not isinstance(value, dict):
            keys = ", ".join(f"{prefix}{key}.{f.name}" for f in dataclasses.fields(nested))
            raise _error(f"{prefix}{key}={value!r} must be a block of keys ({keys}), not a value")
        if nested is not None:
            _check(nested, value, f"{prefix}{key}.", where)
    try:
        OmegaConf.merge(OmegaConf.structured(schema), values)
    except OmegaConfBaseException as err:
        key = f"{prefix}{err.full_key}" if getattr(err, "full_key", None) else prefix.rstrip(".")
        value = _lookup(values, str(getattr(err, "full_key", "") or ""))
        default = _lookup(dataclasses.asdict(schema()), str(getattr(err, "full_key", "") or ""))
        expected = _expected_type(schema, str(getattr(err, "full_key", "") or ""))
        raise _error(f"{key}={value!r} has the wrong type: expected {expected} ({where}'s default is "
                     f"{default!r})") from None


def valid_keys(key: str, names: list[str]) -> str:
    """What to tell a user who typed ``key``: the closest valid names, then the valid names."""
    close = difflib.get_close_matches(key, names, n=3)
    hint = f"did you mean {' or '.join(close)}? " if close else ""
    if len(names) <= 12:
        return f"{hint}valid keys: {', '.join(names)}"
    return f"{hint}valid keys: {', '.join(names[:12])}, ... (all: wnepo-train --cfg job)"


def _parts(dotted: str) -> list[str]:
    """``"a.b[1]"`` -> ``["a", "b", "1"]`` (OmegaConf's ``full_key`` of a list item)."""
    return [p for p in dotted.replace("[", ".").replace("]", "").split(".") if p]


def _lookup(values: Any, dotted: str) -> Any:
    for part in _parts(dotted):
        if isinstance(values, dict):
            values = values.get(part)
        elif isinstance(values, list) and part.isdigit() and int(part) < len(values):
            values = values[int(part)]
        else:
            return None
    return values


def _expected_type(schema: type, dotted: str) -> str:
    tp: Any = schema
    for part in _parts(dotted):
        if dataclasses.is_dataclass(tp):
            hints = {f.name: f.type for f in dataclasses.fields(tp)}
            tp = hints.get(part, Any)
            tp = _dataclass_of(tp, schema) or tp
        else:
            inner = getattr(tp, "__args__", None)
            tp = inner[0] if inner else Any
    if dataclasses.is_dataclass(tp):
        return "a block of keys"
    name = getattr(tp, "__name__", None) or str(tp).replace("typing.", "")
    return name.replace("NoneType", "null")


def _dataclass_of(tp: Any, owner: type) -> type | None:
    """The dataclass a field's annotation names (annotations are strings under postponed evaluation)."""
    if isinstance(tp, str):
        tp = globals().get(tp) or getattr(owner, "_nested", {}).get(tp)
    return tp if isinstance(tp, type) and dataclasses.is_dataclass(tp) else None


def _error(message: str) -> Exception:
    return ConfigError(message)


def buffer_problem(buffer: Any) -> str | None:
    """One line saying what is wrong with the ``buffer`` group's values, or None: its kind, sizes and discount
    (what a method may add, e.g. which samplers it can use, the method checks itself). ``buffer`` is the group
    as a mapping (a ``DictConfig`` or plain data)."""
    kind = buffer.get("kind")
    if kind not in ("weighted", "fifo"):
        return f"buffer.kind={kind!r} is unknown; valid: weighted, fifo"
    slice_len = buffer.get("slice_len")
    if not (is_int(slice_len) and slice_len > 0):
        return f"buffer.slice_len={slice_len!r} must be an integer > 0"
    if kind == "fifo":
        most = buffer.get("capacity_transitions")
        return None if is_int(most) and most > 0 else f"buffer.capacity_transitions={most!r} must be an integer > 0"
    capacity = buffer.get("capacity")
    if not (is_int(capacity) and capacity > 0):
        return f"buffer.capacity={capacity!r} must be an integer > 0"
    most = buffer.get("max_transitions")
    if not (most is None or (is_int(most) and most > 0)):
        return f"buffer.max_transitions={most!r} must be an integer > 0 or null"
    gamma = buffer.get("gamma")
    if not (gamma is None or (is_number(gamma) and 0 <= gamma <= 1)):
        return f"buffer.gamma={gamma!r} must be a discount in [0, 1] or null (the method's algo.gamma)"
    return None


def compose_packaged(overrides: list[str], return_hydra_config: bool = False) -> DictConfig:
    """The packaged config (``wnepo.conf``) composed with ``overrides``, inside a running Hydra app (which has
    already initialised Hydra on that config) or outside one."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose("config", overrides=overrides, return_hydra_config=return_hydra_config)
    with initialize_config_module("wnepo.conf", version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=return_hydra_config)


@functools.cache
def derived_schema(group: str, option: str | None) -> type | None:
    """The dataclass of ``group``'s option ``option`` (``algo=ppo``...), from its packaged defaults; None for
    an unknown option (the group's own check reports it)."""
    from hydra.errors import HydraException

    overrides = [f"{group}={option}"] if option else []
    if group == "expert" and option:
        overrides.insert(0, "algo=ilqg")
    if group == "control":
        overrides = ["algo=ilqg"]
    try:
        defaults = compose_packaged(overrides)
    except HydraException:
        return None
    section = OmegaConf.to_container(defaults, resolve=True).get(group)
    if section is None:
        return None
    return _make_dataclass(f"{group}_{option or 'defaults'}", section, group)


def _make_dataclass(name: str, defaults: dict, path: str) -> type:
    fields_, nested = [], {}
    for key, default in defaults.items():
        if isinstance(default, dict):
            sub = _make_dataclass(f"{name}_{key}", default, f"{path}.{key}")
            nested[sub.__name__] = sub
            fields_.append((key, sub, field(default_factory=sub)))
            continue
        tp = _type_of(default)
        if f"{path}.{key}" in NULLABLE and default is not None:
            tp = tp | None
        if isinstance(default, list):
            value = field(default_factory=lambda d=default: list(d))
        else:
            value = field(default=default)
        fields_.append((key, tp, value))
    cls = dataclasses.make_dataclass(name, fields_)
    cls._nested = nested
    return cls


def _type_of(default: Any) -> Any:
    if default is None:
        return Any
    if isinstance(default, bool):
        return bool
    if isinstance(default, int):
        return int
    if isinstance(default, float):
        return float
    if isinstance(default, str):
        return str
    if isinstance(default, list | ListConfig):
        kinds = {_type_of(v) for v in default}
        return list[kinds.pop()] if len(kinds) == 1 and Any not in kinds else list[Any]
    return Any


__all__ = ["NULLABLE", "RunConfig", "check_config", "derived_schema", "ignored_network_keys"]
