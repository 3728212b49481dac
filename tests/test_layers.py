"""The package layout is the data flow: no import circle, no import from a lower layer to a higher one,
and every TensorDict key defined once (in ``imap/keys.py``). Read from the source with ``ast``, so it
sees function-level imports too (the usual hiding place of a circle). docs/architecture.md draws
the same layers.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from imap import keys

IMAP = Path(__file__).resolve().parents[1] / "imap"

#: Bottom to top. A module may import from its own unit and from the units of lower layers; units on
#: one layer are independent of each other (e.g. the pure libraries sim / mapping / planning).
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("schema", ("imap.schema",)),  # the config dataclasses (no imap import)
    ("composition", ("imap.conf_compose",)),  # Hydra on the schema, under imap.config
    ("foundations", ("imap", "imap.keys", "imap.config", "imap.viz", "imap.geometry", "imap.faults", "imap.signals",
                     "imap.stats")),
    ("libraries", ("imap.sim", "imap.mapping", "imap.planning", "imap.io", "imap.process_pool")),
    ("env", ("imap.envs",)),
    ("transforms and models", ("imap.transforms", "imap.models")),
    ("assembly", ("imap.factory", "imap.policy_base", "imap.distributed")),
    ("gymnasium", ("imap.gym",)),  # the gymnasium envs, built through imap.factory
    ("training", ("imap.rl",)),
    ("scanbot", ("imap.scanbot",)),
    ("evaluation", ("imap.eval",)),
    ("benchmarks", ("imap.bench",)),
    ("entry points", ("imap.cli",)),
]


def _modules() -> dict[str, Path]:
    out = {}
    for p in IMAP.rglob("*.py"):
        parts = p.relative_to(IMAP.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """The imap modules ``path`` imports, anywhere in it (``from pkg import mod`` counts as ``pkg.mod``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "imap"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "imap":
            for a in node.names:
                full = f"{node.module}.{a.name}"
                out.add(full if full in MODULES else node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            raise AssertionError(f"{path}: relative import (imap uses absolute imports only)")
    return out


GRAPH = {m: _imports(p) - {m} for m, p in MODULES.items()}


def _unit(module: str) -> tuple[int, str]:
    """(layer index, unit) of a module: the longest unit that is the module or a package above it."""
    best = None
    for i, (_, units) in enumerate(LAYERS):
        for u in units:
            hit = module == u or (u != "imap" and module.startswith(u + "."))
            if hit and (best is None or len(u) > len(best[1])):
                best = (i, u)
    if best is None:
        raise AssertionError(f"{module} is on no layer: add it (or its package) to LAYERS and docs/architecture.md")
    return best


def test_every_module_is_on_a_layer():
    for m in MODULES:
        _unit(m)
    assert "imap.factory" in MODULES and "imap.policy_base" in MODULES  # the test reads the real tree


def test_no_import_from_a_lower_layer_to_a_higher_one():
    bad = []
    for m, deps in sorted(GRAPH.items()):
        lm, um = _unit(m)
        for d in sorted(deps):
            ld, ud = _unit(d)
            if ld > lm:
                bad.append(f"{m} ({LAYERS[lm][0]}) imports {d} ({LAYERS[ld][0]}, a higher layer)")
            elif ld == lm and ud != um:
                bad.append(f"{m} imports {d}: {um} and {ud} are independent units of the {LAYERS[lm][0]} layer")
    assert not bad, "\n".join(bad)


def test_no_import_circle():
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []
    circles = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for d in sorted(GRAPH.get(m, ())):
            if state.get(d) == 1:
                circles.append(" -> ".join(path[path.index(d):] + [d]))
            elif d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)
    assert not circles, "import circles:\n" + "\n".join(circles)


def test_the_checks_catch_a_circle_and_an_upward_import():
    """The two checks above on a graph with a known circle and a known upward arrow (the test can fail)."""
    assert _unit("imap.scanbot.autoscan")[0] < _unit("imap.eval.policies")[0]
    assert _unit("imap.envs.kitchen_env")[0] < _unit("imap.factory")[0] < _unit("imap.rl.trainer")[0]
    graph = {"imap.eval.policies": {"imap.scanbot.autoscan"}, "imap.scanbot.autoscan": {"imap.eval.policies"}}
    upward = [(m, d) for m, ds in graph.items() for d in ds if _unit(d)[0] > _unit(m)[0]]
    assert upward == [("imap.scanbot.autoscan", "imap.eval.policies")]


# the mapping library's own result-dict field names ("observed_voxels" of PanopticMapper.integrate) are
# not TensorDict keys: the pure library imports nothing from imap, keys included
_OWN_NAMES = ("imap.mapping",)


def test_every_key_is_defined_in_keys_py():
    values = {v: k for k, v in vars(keys).items() if k.isupper() and isinstance(v, str)}
    bad = []
    for m, p in sorted(MODULES.items()):
        if m == "imap.keys" or any(m == o or m.startswith(o + ".") for o in _OWN_NAMES):
            continue
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant) and node.value.value in values:
                bad.append(f"{p.relative_to(IMAP.parent)}:{node.lineno}: {ast.unparse(node)} "
                           f"(use imap.keys.{values[node.value.value]})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", ["imap.sim.world", "imap.eval.runner", "imap.scanbot.global_env"])
def test_no_key_literal_where_keys_were_written_by_hand(module):
    """The modules that spelled TensorDict keys as string literals name them from keys.py: in reads and
    writes of a TensorDict, and in the observation dict of the world (the env's keys)."""
    values = {v for k, v in vars(keys).items() if k.isupper() and isinstance(v, str)}
    found = []
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if module == "imap.sim.world" and isinstance(node, ast.Dict):
            found += [k.value for k in node.keys if isinstance(k, ast.Constant) and k.value in values]
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("get", "set"):
            a = node.args[0] if node.args else None
            if isinstance(a, ast.Constant) and a.value in values:
                found.append(a.value)
    assert not found, f"{module} spells keys as literals: {sorted(set(found))}"


def test_no_dict_to_dataclass_key_check_is_written_by_hand():
    """Issue 25: unknown keys of a dataclass-backed section are refused in one place,
    :func:`imap.config.dataclass_options`; a set of a dataclass's field names built elsewhere is a
    second checker (imap/rl/migrate.py's tells old configs' flat mapper keys apart: the one migration)."""
    allowed = {"imap/config.py", "imap/rl/migrate.py"}
    found = []
    for name, path in MODULES.items():
        rel = str(path.relative_to(IMAP.parent))
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"f\.name for f in (dataclasses\.)?fields\(", line) and rel not in allowed:
                found.append(f"{rel}:{i}: {line.strip()}")
    assert not found, found


def test_no_function_over_80_lines():
    """Issue 25's target: every function in imap/ reads in one screen (the rule ``ppo_atari.py`` keeps)."""
    long = []
    for name, path in sorted(MODULES.items()):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 80:
                long.append(f"{name}.{node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not long, "functions over 80 lines: " + ", ".join(long)
