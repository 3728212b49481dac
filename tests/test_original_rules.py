"""The original code's rules as options (issue 23): put rewards keyed by AI2-THOR's receptacles
(``env.put_receptacles: counter_run``), its affordance channels (``env.affordance_channels:
original``) and its snap to the grid after ``move_ahead`` (``env.movement: grid``). Real SAPIEN
kitchens; the default of each keeps today's world."""

from __future__ import annotations

import numpy as np
import pytest

from imap import keys
from imap.sim.world import KitchenWorld, WorldConfig

SCENE = "kitchen_train_00"


def _world(**options) -> KitchenWorld:
    w = KitchenWorld(WorldConfig(scenes=SCENE, **options))
    w.reset(3)
    return w


def _take_and_put(w: KitchenWorld, surface: int) -> float:
    """Take the first free pickupable object, put it onto ``surface`` (the world's own put, at a
    pose on the surface's centre); the put's ``new_interaction``."""
    k = w.kitchen
    oid = next(o.id for o in k.objects if o.pickupable and k.support[o.index] >= 0)
    w._targets["take"] = oid
    assert w.step(w.actions.index("take"))[keys.ACTION_SUCCESS]
    T = k.surfaces[surface].T_world_surface @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.08], [0, 0, 0, 1.0]])
    w._targets["put"] = (surface, T)
    out = w.step(w.actions.index("put"))
    assert out[keys.ACTION_SUCCESS]
    return out[keys.NEW_INTERACTION]


def test_counter_run_pays_one_put_per_counter_run():
    """Two tops of one counter run: with ``counter_run`` the second put pays nothing (one
    ``CounterTop``), with ``surface`` it pays again; another receptacle pays in both — but not with
    ``object``, where only the first put of the (same) object pays."""
    for rule, second, third in (("counter_run", 0.0, 1.0), ("surface", 1.0, 1.0), ("object", 0.0, 0.0)):
        w = _world(put_receptacles=rule)
        try:
            runs = w.kitchen.counter_runs()
            tops = [s.index for s in w.kitchen.surfaces if s.name.endswith("/top") and
                    (runs == runs[s.index]).sum() > 1]
            a = tops[0]
            b = next(i for i in tops if i != a and runs[i] == runs[a])
            other = next(s.index for s in w.kitchen.surfaces if runs[s.index] != runs[a] and not s.on_object
                         and w._surface_open[s.index])
            assert _take_and_put(w, a) == 1.0
            assert _take_and_put(w, b) == second, rule
            assert _take_and_put(w, other) == third, rule
        finally:
            w.close()


def test_counter_runs_group_only_counter_tops_of_one_wall():
    w = _world()
    try:
        k, runs = w.kitchen, w.kitchen.counter_runs()
        shared = [s for s in k.surfaces if (runs == runs[s.index]).sum() > 1]
        assert shared and all(s.name.endswith("/top") and s.name.split("_")[0] in ("cabinet", "drawers")
                              for s in shared)
        for s in shared:  # one run: one facing and one height
            mates = [t for t in shared if runs[t.index] == runs[s.index]]
            assert np.allclose([t.T_world_surface[2, 3] for t in mates], s.T_world_surface[2, 3], atol=0.02)
            assert np.allclose([t.T_world_surface[:2, 0] for t in mates], s.T_world_surface[:2, 0], atol=1e-3)
        assert len(set(runs)) < len(k.surfaces)
    finally:
        w.close()


def _channels(w: KitchenWorld, out: dict):
    A = out[keys.AFFORDANCE].astype(bool)
    return A[w.cfg.affordances.index("take")], A[w.cfg.affordances.index("put")], out[keys.INSTANCE][0]


def test_original_channels_mark_objects_and_include_the_held_one():
    """``original``: take marks every pickupable pixel (the held object's too), put marks whole
    non-pickupable receptacles and never a pickupable pixel; ``imap``'s put pixels of fixtures lie
    inside the original's, and ``imap`` leaves the held object out of both."""
    ours, orig = _world(), _world(affordance_channels="original")
    try:
        rng = np.random.default_rng(0)
        seen_held = False
        for step in range(40):
            a = int(rng.integers(5)) if step != 10 else ours.actions.index("take")
            if step == 10:  # both take the same object by hand, whatever is in view
                for w in (ours, orig):
                    w._targets["take"] = next(o.id for o in w.kitchen.objects if o.pickupable)
            o1, o2 = ours.step(a), orig.step(a)
            assert np.array_equal(o1[keys.INSTANCE], o2[keys.INSTANCE])  # same world, only channels differ
            t1, p1, inst = _channels(ours, o1)
            t2, p2, _ = _channels(orig, o2)
            pick = orig.kitchen.pickupable[inst]
            assert np.array_equal(t2, pick) and not (p2 & pick).any()
            assert not (p1 & ~pick & ~p2).any()
            held = int(o2[keys.HELD_OBJECT])
            if held and (inst == held).any():
                seen_held = True
                assert t2[inst == held].all() and not t1[inst == held].any() and not p1[inst == held].any()
            assert np.array_equal(o1[keys.ACTION_MASK], o2[keys.ACTION_MASK])
        assert seen_held
    finally:
        ours.close(), orig.close()


def test_grid_movement_snaps_to_cell_centres():
    """``grid``: after every successful ``move_ahead`` (headings every 30°) the agent stands on a
    cell centre, as the original's teleport back onto the grid; ``continuous`` leaves the grid."""
    for rule in ("grid", "continuous"):
        w = _world(movement=rule)
        try:
            g, rng, off = w.kitchen.grid, np.random.default_rng(1), []
            for _ in range(120):
                a = w.actions.index("move_ahead") if rng.random() < 0.6 else w.actions.index("rotate_left")
                w.step(a)
                cx, cy = g.cell_center(*g.cell_of(w.agent.x, w.agent.y))
                off.append(np.hypot(w.agent.x - cx, w.agent.y - cy))
            assert (max(off) < 1e-9) == (rule == "grid"), (rule, max(off))
            assert g.is_free(w.agent.x, w.agent.y)
        finally:
            w.close()


@pytest.mark.parametrize("option,value,allowed", [("put_receptacles", "thor", "surface, counter_run, object"),
                                                  ("affordance_channels", "gt", "imap, original"),
                                                  ("movement", "snap", "continuous, grid")])
def test_bad_rule_is_one_line(option, value, allowed):
    with pytest.raises(ValueError, match=f"{option} must be one of {allowed}, got '{value}'"):
        WorldConfig(scenes=SCENE, **{option: value}).validate()
