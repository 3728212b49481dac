"""Scene registry and procedural layouts (pure data: no renderer needed)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from imap.sim.objects import CATEGORIES
from imap.sim.scenes import EVAL_SCENES, TRAIN_SCENES, get_scene, resolve_scenes


def _signature(spec) -> dict:
    return {
        "size": list(spec.size),
        "fixtures": [[f.name, f.category, np.round(f.T_world_fixture[:3, 3], 4).tolist()] for f in spec.fixtures],
        "objects": [[n, m.category, round(m.height, 5)] for n, m in zip(spec.object_names, spec.objects)],
    }


def test_splits_are_big_enough_and_named():
    assert len(TRAIN_SCENES) >= 30 and len(EVAL_SCENES) >= 5
    assert resolve_scenes("train") == list(TRAIN_SCENES)
    assert resolve_scenes(["eval", "occlusion_shelf"]) == [*EVAL_SCENES, "occlusion_shelf"]
    # the held-out test split: other names, other layouts than the train and eval kitchens
    from imap.sim.scenes import TEST_SCENES

    assert resolve_scenes("test") == list(TEST_SCENES) and len(TEST_SCENES) >= 5
    assert not set(TEST_SCENES) & (set(TRAIN_SCENES) | set(EVAL_SCENES))
    seen = {json.dumps(_signature(get_scene(n))["objects"]) for n in (*EVAL_SCENES, *TRAIN_SCENES[:5])}
    assert all(json.dumps(_signature(get_scene(n))["objects"]) not in seen for n in TEST_SCENES)


def test_unknown_scene_error_names_the_valid_ones():
    with pytest.raises(ValueError, match="unknown scene 'kitchen_trian_01'.*kitchen_train_01.*'train'"):
        resolve_scenes("kitchen_trian_01")


def test_layouts_are_reproducible_across_processes():
    here = _signature(get_scene("kitchen_train_03"))
    code = ("import json; from imap.sim.scenes import get_scene; from tests.test_scenes import _signature; "
            "print(json.dumps(_signature(get_scene('kitchen_train_03'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(__import__('pathlib').Path(__file__).parents[1]))
    assert json.loads(out.stdout) == json.loads(json.dumps(here))


def test_train_and_eval_layouts_are_disjoint_and_varied():
    sigs = {name: json.dumps(_signature(get_scene(name))["fixtures"]) for name in (*TRAIN_SCENES, *EVAL_SCENES)}
    assert len(set(sigs.values())) == len(sigs), "two scenes share a layout"
    sizes = {tuple(get_scene(n).size) for n in TRAIN_SCENES}
    assert len(sizes) >= 8


def test_kitchens_have_the_required_furniture_and_objects():
    seen_categories = set()
    for name in (*TRAIN_SCENES, *EVAL_SCENES):
        spec = get_scene(name)
        cats = {f.category for f in spec.fixtures}
        assert {"Room", "Cabinet", "Sink", "Fridge"} <= cats, (name, cats)
        joints = {link.joint for f in spec.fixtures for link in f.links}
        assert {"revolute", "prismatic"} <= joints, name
        assert 20 <= len(spec.objects) <= 32
        seen_categories |= {m.category for m in spec.objects}
        grid = spec.nav_grid()
        assert grid.num_reachable >= 40, name
    assert len(seen_categories) >= 20 and seen_categories <= set(CATEGORIES)
    stoves = sum("Stove" in {f.category for f in get_scene(n).fixtures} for n in TRAIN_SCENES)
    tables = sum("DiningTable" in {f.category for f in get_scene(n).fixtures} for n in TRAIN_SCENES)
    assert stoves >= 20 and tables >= 20


def test_joint_limits_are_set():
    spec = get_scene("kitchen_train_00")
    for f in spec.fixtures:
        for link in f.links:
            if link.openable:
                lo, hi = link.limits
                assert lo < hi and lo <= link.closed_q <= hi and lo <= link.open_q <= hi
                assert link.open_q != link.closed_q
