"""Objects of a run (tensordicts, dataclasses, NumPy random states) to plain data that
``torch.load(weights_only=True)`` reads back, and back again.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"a": torch.zeros(3, 2), ("next", "b"): torch.ones(3)}, batch_size=[3])
    >>> back = tensordict_from_plain(tensordict_to_plain(td))
    >>> back.batch_size, bool((back["next", "b"] == 1).all())
    (torch.Size([3]), True)
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase


def tensordict_to_plain(td: TensorDictBase) -> dict:
    """``{"batch_size": [..], "data": nested dict of tensors}`` (copies, detached from ``td``)."""
    return {"batch_size": list(td.batch_size), "data": td.detach().clone().to_dict()}


def tensordict_from_plain(plain: dict) -> TensorDict:
    """Inverse of :func:`tensordict_to_plain`."""
    return TensorDict(plain["data"], batch_size=plain["batch_size"])


def dataclasses_to_json(items: list) -> str:
    """A list of (nested) dataclass instances of plain fields as JSON (floats round-trip exactly, NaN kept)."""
    return json.dumps([dataclasses.asdict(item) for item in items])


def dataclasses_from_json(cls: type, text: str) -> list:
    """Inverse of :func:`dataclasses_to_json` for instances of ``cls``."""
    return [_build(cls, value) for value in json.loads(text)]


def _build(tp: Any, value: Any) -> Any:
    if value is None:
        return None
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return tp(**{f.name: _build(hints[f.name], value[f.name]) for f in dataclasses.fields(tp) if f.name in value})
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        (inner, *_) = typing.get_args(tp) or (Any,)
        return origin(_build(inner, v) for v in value)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(tp):
            if option is not type(None):
                return _build(option, value)
    return value




def random_state_to_plain(state: tuple) -> dict:
    """A NumPy ``RandomState.get_state()`` tuple as ``{"name", "keys": int64 (624,), "pos", "has_gauss",
    "cached_gaussian"}`` (tensors and plain numbers)."""
    name, keys, pos, has_gauss, cached = state
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}


def random_state_from_plain(plain: dict) -> tuple:
    """Inverse of :func:`random_state_to_plain`: the tuple ``RandomState.set_state`` takes."""
    return (plain.get("name", "MT19937"), plain["keys"].numpy().astype(np.uint32), int(plain["pos"]),
            int(plain["has_gauss"]), float(plain["cached_gaussian"]))


__all__ = ["dataclasses_from_json", "dataclasses_to_json", "random_state_from_plain", "random_state_to_plain",
           "tensordict_from_plain", "tensordict_to_plain"]
