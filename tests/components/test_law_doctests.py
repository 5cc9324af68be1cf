"""The examples in the laws' docstrings are values that must hold (STYLE.md: each law's
docstring checks one number): run them as tests, over every module of components/laws/."""
import doctest
import importlib
import pkgutil

import pytest

from washlab.components import laws, registry

MODULES = [m.name for m in pkgutil.iter_modules(laws.__path__, laws.__name__ + ".")]


def test_every_law_module_is_collected():
    assert {"washlab.components.laws.friction", "washlab.components.laws.hysteresis",
            "washlab.components.laws.feet", "washlab.components.laws.springs",
            "washlab.components.laws.bushings", "washlab.components.laws.ops"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed"
    assert result.attempted > 0, f"{name} has no example"


def test_registry_examples():
    result = doctest.testmod(registry, verbose=False)
    assert result.failed == 0 and result.attempted > 0
