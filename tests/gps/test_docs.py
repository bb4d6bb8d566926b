"""The examples in the wnepo.gps docstrings run and print what they claim."""

import doctest
import importlib

import pytest

MODULES = ["wnepo.gps", "wnepo.gps.badmm", "wnepo.gps.imitation", "wnepo.gps.policy_fit"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
