"""Deprecated shim; removed once the algorithms stop drawing figures."""

from wnepo.reporting.figures import save_figure  # noqa: F401
