"""The examples in the docstrings run, and print what they say (doctest)."""

import doctest
import importlib

import pytest

MODULES = ["shimmy_jax.simulation._simulate", "shimmy_jax.simulation._settings", "shimmy_jax.simulation._solve",
           "shimmy_jax.analysis._critical"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    failed, attempted = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE, raise_on_error=False,
                                        verbose=False, report=True)
    assert attempted > 0, f"{name} has no examples"
    assert failed == 0
