"""The examples in imap's docstrings run and say what they show (``>>>`` lines not marked
``# doctest: +SKIP``): a docstring example that no longer works is a doc that lies."""

from __future__ import annotations

import doctest
import importlib
import importlib.util
import pkgutil

import pytest

import imap

MODULES = sorted(m.name for m in pkgutil.walk_packages(imap.__path__, "imap.")
                 if not m.name.startswith("imap.sim.shaders"))


def _with_examples() -> list[str]:
    out = []
    for name in MODULES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin and spec.origin.endswith(".py"):
            with open(spec.origin) as f:
                if ">>>" in f.read():
                    out.append(name)
    return out


@pytest.mark.parametrize("name", _with_examples())
def test_the_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (python -m doctest -v)"
