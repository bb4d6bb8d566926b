"""The project's one configuration error, raised by every layer's checks and shown by the entry points as one
line (``wnepo-train``, ``wnepo-eval``, ``wnepo-render``)."""

from __future__ import annotations

from typing import Any


class ConfigError(ValueError):
    """A bad config value, reported as one line before anything is simulated; the message names the key."""


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(message)


def is_int(value: Any) -> bool:
    """An integer, and not a bool (a config's ``true`` is not a count)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or a float, and not a bool."""
    return isinstance(value, int | float) and not isinstance(value, bool)


__all__ = ["ConfigError", "is_int", "is_number", "require"]
