"""The examples in the wnepo.control docstrings run and print what they claim."""

import doctest
import importlib

import pytest

MODULES = ["controller", "cost", "dynamics", "gmm", "lqr", "prior"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"wnepo.control.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
