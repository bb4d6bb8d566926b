"""Runs every gps test single-threaded (see ``one_torch_thread`` in ``tests/conftest.py``)."""

import pytest


@pytest.fixture(autouse=True)
def _single_threaded(one_torch_thread):
    yield
