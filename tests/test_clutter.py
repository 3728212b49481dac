"""The cluttered world (env.placement: clutter, lying objects, the turned put), the visibility ceiling
(imap-eval ceiling), the design-aware intervals and the frontier_look baseline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from imap.cli.eval import main as eval_main
from imap.sim import visibility
from imap.sim.clutter import PlacementError, is_upright
from imap.sim.world import KitchenWorld, WorldConfig

ROOT = Path(__file__).resolve().parents[1]
CLUTTER = dict(placement="clutter", lying_fraction=0.7, put_yaw="turned", interaction=True)


@pytest.fixture(scope="module")
def clutter_world() -> KitchenWorld:
    w = KitchenWorld(WorldConfig(scenes="kitchen_eval_00", **CLUTTER))
    yield w
    w.close()


def _poses(world) -> np.ndarray:
    return np.stack([o.T_world_obj for o in world.kitchen.objects])


def _touching(world) -> float:
    """Share of the objects whose footprint is within 1 cm of another's on the same surface."""
    n = close = 0
    for fp in world.kitchen._placed.values():
        P = np.asarray(fp, np.float64)
        for i in range(len(P)):
            gap = np.hypot(*(P[:, :2] - P[i, :2]).T) - P[:, 2] - P[i, 2]
            gap[i] = np.inf
            close += bool((gap < 0.01).any())
            n += 1
    return close / max(n, 1)


def test_clutter_placement_is_drawn_from_the_episode_seed_and_differs_from_spread(clutter_world):
    clutter_world.reset(7)
    a = _poses(clutter_world)
    clutter_world.reset(8)
    clutter_world.reset(7)
    np.testing.assert_array_equal(a, _poses(clutter_world))  # the episode seed alone decides it
    packed = _touching(clutter_world)
    spread = KitchenWorld(WorldConfig(scenes="kitchen_eval_00", interaction=True))
    try:
        spread.reset(7)
        assert packed > 0.4 and packed > 3 * _touching(spread), (packed, _touching(spread))  # clusters
        assert all(is_upright(o.T_world_obj) for o in spread.kitchen.objects)
    finally:
        spread.close()


def test_every_object_of_a_cluttered_kitchen_can_be_taken_and_some_lie(clutter_world):
    lying = 0
    for seed in (0, 1, 2):
        clutter_world.reset(seed)
        k = clutter_world.kitchen
        scene = visibility.kitchen_scene(k)
        poses = visibility.PoseSet.of_world(clutter_world)
        from imap.geometry import sample_mesh_points

        for o in k.objects:
            P = visibility.world_points(sample_mesh_points(o.mesh_vertices, o.mesh_triangles, 64, seed=0),
                                        o.T_world_obj)
            ok, pose = visibility.takeable(scene, poses, P, clutter_world.cfg.reach)
            assert ok and pose is not None, (seed, o.name)
        lying += sum(not is_upright(o.T_world_obj) for o in k.objects)
        # nothing floats or sinks: every object rests on its surface (lowest point within 2 mm above it)
        for oi, o in enumerate(k.objects):
            s = k.surfaces[int(k.support[oi])]
            z = visibility.world_points(o.mesh_vertices, o.T_world_obj)[:, 2].min()
            assert -0.002 < z - s.T_world_surface[2, 3] < 0.004, (seed, o.name, s.name)
    assert lying >= 3


def test_an_upside_down_vessel_holds_nothing_and_take_rights_it_and_turns_it(clutter_world):
    """The put of a cluttered world lands an object upright and turned half round relative to the agent."""
    w = clutter_world
    for seed in range(40):
        w.reset(seed)
        k = w.kitchen
        lying = [o for o in k.objects if o.category in ("Bowl", "Pot", "Pan") and not is_upright(o.T_world_obj)]
        if lying:
            break
    assert lying, "no upside-down vessel in 40 episodes"
    surface = next(s for s in k.surfaces if s.on_object and s.owner == lying[0].id)
    assert not w._surface_open[surface.index]  # an upside-down bowl is no receptacle
    # take it (by hand, as the take action would) and compare the turned yaw with the kept one
    from imap.sim.actions import Hand

    agent = w.agent
    T0 = lying[0].T_world_obj.copy()
    hand = Hand()
    hand.take(k, lying[0].id, agent, w._yaw_step, w.cfg.camera.eye_height, turn=True)
    assert is_upright(lying[0].T_world_obj)
    turned = hand.T_agent_held.copy()
    k._set_object_pose(lying[0].index, T0)
    w.reset(seed)
    hand2 = Hand()
    hand2.take(k, lying[0].id, agent, w._yaw_step, w.cfg.camera.eye_height, turn=False)
    yaw = lambda T: np.arctan2(T[1, 0], T[0, 0])  # noqa: E731
    assert abs(np.angle(np.exp(1j * (yaw(turned) - yaw(hand2.T_agent_held) - np.pi)))) < 1e-6
    w.reset(seed)


def test_a_kitchen_that_cannot_keep_every_object_takeable_falls_back_to_spread_and_says_so(monkeypatch):
    monkeypatch.setattr(visibility, "takeable", lambda *a, **k: (False, None))
    w = KitchenWorld(WorldConfig(scenes="tiny_kitchen", **CLUTTER))
    try:
        w.reset(0)
        assert "cannot be placed where a reachable pose can take them" in w.placement_fallback
        assert w.placement_fallbacks == 1
        assert all(is_upright(o.T_world_obj) for o in w.kitchen.objects)  # the spread placement
        w.reset(0)
        assert w.placement_fallbacks == 2
        with pytest.raises(PlacementError, match=r"cannot be placed where a reachable pose can take them.*"
                                                  r"lower env.lying_fraction"):
            w._ensure_takeable(np.random.default_rng(0), "tiny_kitchen")
    finally:
        w.close()
    monkeypatch.undo()
    w = KitchenWorld(WorldConfig(scenes="kitchen_train_17", **CLUTTER))
    try:  # the crowded kitchen of the 244-reset sweep: packing finds room wherever some is left
        for seed in range(6):
            w.reset(seed)
        assert w.placement_fallbacks <= 1
    finally:
        w.close()
    for bad, match in ((dict(placement="heap"), "placement must be one of spread, clutter, got 'heap'"),
                       (dict(lying_fraction=1.5), r"lying_fraction must be in \[0, 1\]"),
                       (dict(put_yaw="random"), "put_yaw must be one of kept, turned")):
        with pytest.raises(ValueError, match=match):
            WorldConfig(scenes="tiny_kitchen", **bad).validate()


def test_clutter_configs_compose_on_the_papers_and_leave_them_alone():
    from imap.config import load_config, to_container

    for name, interaction in (("nav", False), ("interact_nav", True), ("interact", True)):
        c = to_container(load_config(ROOT / "conf" / "clutter" / f"{name}.yaml"))
        paper = to_container(load_config(ROOT / "conf" / f"{name}.yaml"))
        assert c["name"] == f"clutter_{name}"
        assert (c["env"]["placement"], c["env"]["lying_fraction"], c["env"]["put_yaw"]) == ("clutter", 0.7, "turned")
        assert c["mapping"]["mapper"]["object_voxel_size"] == 0.01
        assert paper["env"]["placement"] == "spread" and paper["mapping"]["mapper"]["object_voxel_size"] == 0.02
        assert c["env"]["interaction"] == paper["env"]["interaction"] == interaction
        assert c["reward"] == paper["reward"] and c["train"] == paper["train"]


def test_clutter_env_specs():
    from torchrl.envs.utils import check_env_specs

    from imap.factory import build_env

    env = build_env({}, num_envs=2, seed=0, env={"scenes": "tiny_kitchen", **CLUTTER})
    try:
        check_env_specs(env)
    finally:
        env.close()


def test_ceiling_episodes_are_the_protocols_episodes():
    from imap.eval.ceiling import CeilingJob, episode_seeds
    from imap.factory import build_env

    j = CeilingJob("tiny_kitchen", 3, 0)
    env = build_env({}, num_envs=3, seed=j.env_seed, env={"scenes": j.scene, "interaction": True},
                    masked_actions=False)
    try:
        env.reset()
        assert [w.episode_seed for w in env.base_env.worlds] == episode_seeds(j.env_seed, 3)
    finally:
        env.close()


def test_ceiling_on_the_occlusion_shelf_sees_the_hidden_objects_only_with_interaction(shelf_world):
    from imap.eval.ceiling import object_ceilings

    shelf_world.reset(0)
    rows = {r["object"]: r for r in object_ceilings(shelf_world, 0.1, 5.0, 0.02)}
    hidden = [shelf_world.kitchen.spec.object_names[k] for k in shelf_world.kitchen.spec.groups["hidden"]]
    for r in rows.values():
        assert 0.0 <= r["looking"] <= r["cleared"] <= r["interaction"] <= 1.0
        assert r["looking_at_threshold"] <= r["interaction_at_threshold"] + 1e-9
    look = np.mean([rows[n]["looking_at_threshold"] for n in hidden])
    inter = np.mean([rows[n]["interaction_at_threshold"] for n in hidden])
    assert inter > 0.9 and inter - look > 0.2, (look, inter)  # behind the boxes: interaction pays


def test_ceiling_protocol_end_to_end_and_its_errors(tmp_path, capsys):
    out = tmp_path / "ceil"
    eval_main(["ceiling", "--scenes", "tiny_kitchen", "--episodes", "2", "--out", str(out), "--no-progress",
               "--workers", "1"])
    assert "looking" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert 0.0 < s["looking_ceiling"] <= s["interaction_ceiling"] <= 1.0
    assert set(s["per_scene"]) == {"tiny_kitchen"} and s["threshold_m"] == 0.02
    assert s["at_thresholds"]["2cm"]["looking"] == pytest.approx(s["looking_ceiling"])
    assert s["at_thresholds"]["1cm"]["looking"] <= s["at_thresholds"]["2cm"]["looking"]
    assert s["raw"]["looking"] < s["looking_ceiling"]  # bottoms no ray reaches, dilated by the threshold
    assert s["gap"] is None  # one kitchen: no between-kitchen interval
    assert 0 < s["cpu_s_per_episode"]["max"] < 30
    import csv

    with open(out / "ceiling_objects.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == s["objects"] and {r["episode"] for r in rows} == {"0", "1"}
    for name in ("ceiling.png", "ceiling_by_category.png"):
        assert (out / name).stat().st_size > 5000
    with pytest.raises(SystemExit, match="the ceiling protocol evaluates the world, not policies"):
        eval_main(["ceiling", "--policies", "random", "--scenes", "tiny_kitchen", "--out", str(tmp_path / "x")])
    bad = tmp_path / "bad.yaml"
    for text, match in (("env:\n  placment: clutter\n", "unknown env option 'placment'"),
                        ("env:\n  placement: heap\n", "placement must be one of spread, clutter, got 'heap'")):
        bad.write_text(text)
        with pytest.raises(SystemExit, match=match):
            eval_main(["ceiling", "--config", str(bad), "--scenes", "tiny_kitchen", "--out", str(tmp_path / "z")])
        assert not (tmp_path / "z").exists()  # refused before anything was written
    with pytest.raises(SystemExit, match="unknown --categories Spork"):
        eval_main(["voxels", "--config", str(ROOT / "conf" / "clutter" / "nav.yaml"), "--policies", "frontier",
                   "--categories", "Spork", "--scenes", "tiny_kitchen", "--out", str(tmp_path / "y")])


def test_frontier_look_walks_as_frontier_without_interacting():
    from imap.eval import Job, resolve_policy, run_job

    r = {}
    for name in ("frontier", "frontier_look"):
        r[name] = run_job(Job(resolve_policy(name), "tiny_kitchen", 1, 80, 0, config={"env": {**CLUTTER}}))
    names = r["frontier"]["action_names"]
    look = r["frontier_look"]
    assert not look["interacted"].any()
    assert not np.isin(look["actions"], [names.index("take"), names.index("put")]).any()
    assert r["frontier"]["interacted"].any()  # the same episode: frontier takes something
    np.testing.assert_array_equal(look["episode_seeds"], r["frontier"]["episode_seeds"])


def test_kitchen_clustered_and_seed_level_intervals():
    from imap.eval.stats import kitchen_clustered_difference, seed_level_difference, shown

    # two kitchens x two episodes: the kitchen means are 7.5 and 15, so the interval is t(1) wide
    a = {("k0", 0): 110.0, ("k0", 1): 95.0, ("k1", 0): 130.0, ("k1", 1): 100.0}
    b = {("k0", 0): 100.0, ("k0", 1): 90.0, ("k1", 0): 110.0, ("k1", 1): 90.0}
    d = kitchen_clustered_difference(a, b)
    means = np.array([7.5, 15.0])
    half = 12.706 * means.std(ddof=1) / np.sqrt(2)
    assert d["kitchens"] == 2 and d["episodes"] == 4 and d["mean"] == pytest.approx(11.25)
    assert d["ci95"] == pytest.approx([11.25 - half, 11.25 + half]) and d["per_kitchen"] == {"k0": 7.5, "k1": 15.0}
    assert shown(d) == "not shown"  # every episode favours a, but two kitchens cannot show it
    assert kitchen_clustered_difference({("k0", 0): 1.0, ("k0", 1): 2.0}, {("k0", 0): 0.0, ("k0", 1): 0.0}) is None
    # seeds: Welch over the seed means
    A = {"s0": {("k0", 0): 1.0, ("k1", 0): 3.0}, "s1": {("k0", 0): 2.0, ("k1", 0): 4.0}, "s2": {("k0", 0): 3.0}}
    B = {"s0": {("k0", 0): 0.0}, "s1": {("k0", 0): 1.0}}
    d = seed_level_difference(A, B)
    ma, mb = np.array([2.0, 3.0, 3.0]), np.array([0.0, 1.0])
    assert d["mean"] == pytest.approx(ma.mean() - mb.mean()) and d["seeds"] == [3, 2]
    assert seed_level_difference({"s0": A["s0"]}, B) is None


def test_seeds_named_per_seed_are_one_training_family():
    """Issue 22 names its runs per seed (nav_clutter_s0, nav_clutter_s1): they are one family for the
    seed-level interval; another config, or the same name training differently, is not."""
    from imap.config import load_config, to_container
    from imap.eval.policies import training_family

    conf = Path(__file__).resolve().parents[1] / "conf" / "clutter"
    s0 = to_container(load_config(conf / "nav.yaml", ["seed=0", "name=nav_clutter_s0", "run_dir=/a"]))
    s1 = to_container(load_config(conf / "nav.yaml", ["seed=1", "name=nav_clutter_s1", "run_dir=/b"]))
    other = to_container(load_config(conf / "interact_nav.yaml", ["seed=0", "name=nav_clutter_s0"]))
    lr = to_container(load_config(conf / "nav.yaml", ["seed=1", "name=nav_clutter_s1", "train.lr=0.001"]))
    # a seed trained before train.adapt_threads existed resumes adapting (imap.rl.migrate): same family
    adapting = to_container(load_config(conf / "nav.yaml", ["seed=2", "name=nav_clutter_s2", "train.adapt_threads=true"]))
    assert training_family(s0) == training_family(s1) and training_family(s0).startswith("nav_clutter#")
    assert training_family(adapting) == training_family(s0)
    assert training_family(other) != training_family(s0) and training_family(lr) != training_family(s0)


def test_a_merged_output_groups_seeds_by_the_checkpoint_files_not_by_stale_stored_families():
    """``--include`` merges outputs written by older imap versions, whose stored ``meta["family"]`` was
    digested by another rule (or is missing): the family is read again from the checkpoint while its
    file is there, the stored one used only when it is gone."""
    from imap.eval.policies import training_family
    from imap.eval.protocols import _family
    from imap.rl.checkpoint import load_checkpoint, policy_config

    file = Path(__file__).resolve().parents[1] / "imap" / "checkpoints" / "nav_clutter.pt"
    today = training_family(policy_config(load_checkpoint(file, policy=True)))
    assert _family({"file": str(file), "family": "nav_clutter#000000", "config": "nav_clutter"}) == today
    assert _family({"file": "/gone.pt", "family": "nav_clutter#000000", "config": "nav_clutter"}) == "nav_clutter#000000"
    assert _family({"file": "/gone.pt", "config": "nav_clutter"}) == "nav_clutter"
