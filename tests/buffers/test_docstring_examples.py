"""The examples in the docstrings of wnepo.buffers run and print what they show."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["factory", "layout", "packing", "samplers", "score", "segments", "storage", "writer", "fifo", "keys"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"wnepo.buffers.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
