"""Shared fixtures: SAPIEN scenes are expensive to build (and the first picture of a process
compiles shaders), so tests share built worlds through session-scoped fixtures."""

from __future__ import annotations

import pytest

from imap.sim.world import KitchenWorld, WorldConfig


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
