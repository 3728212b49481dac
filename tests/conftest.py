"""Shared fixtures: SAPIEN scenes are expensive to build (and the first picture of a process
compiles shaders), so tests share built worlds through session-scoped fixtures."""

from __future__ import annotations

import signal

import pytest

from imap.sim.world import KitchenWorld, WorldConfig

# A test run started in the background (`cmd &` in a script, nohup) inherits SIGINT ignored, and
# so would every process the tests start: the Ctrl-C tests (tests/test_run_safety.py,
# tests/test_rerun_sink.py) would then find their children deaf to SIGINT. Ignored signals survive
# exec, handlers do not: a handler here gives the children Python's default Ctrl-C again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def tiny_world() -> KitchenWorld:
    """A world on the tiny kitchen with open/close enabled (all nine actions), objects placed as the
    scene says (some inside closed furniture)."""
    return KitchenWorld(WorldConfig(scenes="tiny_kitchen", open_close=True, enclosed_fraction=None))


@pytest.fixture(scope="session")
def shelf_world() -> KitchenWorld:
    return KitchenWorld(WorldConfig(scenes="occlusion_shelf"))


@pytest.fixture(scope="session")
def train_world() -> KitchenWorld:
    return KitchenWorld(WorldConfig(scenes="kitchen_train_00", open_close=True, enclosed_fraction=None))


# The README's test command runs the files on two processes (pytest-xdist, --dist loadfile), handed
# out in collection order: the longest files first, so that the last file to finish is a short one
# (longest-first scheduling). Seconds of each file in the clean-clone run of 2026-12-23
# (docs/data/suite/2026-12-23d_clean_clone_f82717c_junit.xml; test_train.py less its removed kill -9 test); a file not listed keeps its place
# after these, and a stale figure only costs balance, never a test.
LONGEST_FILES = {"test_distributed.py": 242, "test_train.py": 150, "test_faults.py": 87, "test_run_safety.py": 78,
                 "test_sb3.py": 64, "test_eval.py": 61, "test_config_hydra.py": 57, "test_world.py": 33,
                 "test_memory.py": 33, "test_transforms.py": 30}


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: -LONGEST_FILES.get(item.path.name, 0))  # stable: within a file, its order
