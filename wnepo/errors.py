"""The project's one configuration error, raised by every layer's checks and shown by the entry points as one
line (``wnepo-train``, ``wnepo-eval``, ``wnepo-render``)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad config value, reported as one line before anything is simulated; the message names the key."""


__all__ = ["ConfigError"]
