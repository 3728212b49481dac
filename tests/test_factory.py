"""imap.factory: the one builder of env + transforms from config sections."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from imap import keys
from imap.config import load_config, to_container
from imap.envs import KitchenEnv
from imap.factory import TRAINING_EXCLUDE, build_env, env_factory, find_transform, mapping_options, sections
from imap.mapping import MappingConfig
from imap.sim.agent import CameraConfig
from imap.sim.world import WorldConfig
from imap.transforms import InteractionNavigationReward, MapCompleteness, PanopticMapping

CONF = Path(__file__).resolve().parents[1] / "conf"


def test_one_schema_the_classes_extend_it_and_the_yaml_only_overrides():
    """Issue 25: the config dataclasses are the schema. The classes the sections configure extend
    their section's options (a default is written once), conf/base.yaml holds no value of its own
    but its name, and a missing section means the schema's defaults wherever the env is built."""
    import dataclasses

    from omegaconf import OmegaConf

    from imap.schema import CameraOptions, MapperOptions, RewardSection, RunConfig, WorldOptions

    assert issubclass(WorldConfig, WorldOptions) and issubclass(CameraConfig, CameraOptions)
    assert issubclass(MappingConfig, MapperOptions)
    own = OmegaConf.load(CONF / "base.yaml")
    assert set(own) == {"defaults", "name"} and list(own.defaults) == ["imap_schema", "_self_"]
    base = to_container(load_config(CONF / "base.yaml"))
    assert base == OmegaConf.to_container(OmegaConf.structured(RunConfig))
    reward = InteractionNavigationReward()
    assert base["reward"] == dataclasses.asdict(RewardSection()) == {
        "alpha": reward.alpha, "beta": reward.beta, "voxel_gain": reward.voxel_gain, "voxel_key": reward.voxel_key}
    mapping = mapping_options(base["mapping"])
    assert mapping["enabled"] is False and mapping["completeness_every"] == MapCompleteness(PanopticMapping()).every
    assert mapping["mapper"] == {k: getattr(MappingConfig(), k) for k in mapping["mapper"]}
    world, env = WorldConfig(), sections(base)["env"]
    assert env == {k: (dataclasses.asdict(world.camera) if k == "camera" else getattr(world, k)) for k in env
                   } | {"camera": {k: getattr(world.camera, k) for k in env["camera"]}}
    assert sections(base)["model"] == {"masked_actions": False, "memory": "none", "memory_size": 256}
    assert base["model"]["arch"] == "imap"
    from imap.rl.migrate import LEGACY_MODEL  # what a config saved before model.memory means

    assert {k: base["model"][k] for k in LEGACY_MODEL} == LEGACY_MODEL


def test_every_world_field_is_settable_from_yaml_or_declared_internal():
    """Issue 25: 10 of WorldConfig's fields could not be set from a config."""
    import dataclasses

    from imap.envs.kitchen_env import world_config
    from imap.sim.world import INTERNAL_FIELDS, LEGACY_OPTIONS

    env = to_container(load_config(CONF / "base.yaml"))["env"]
    fields = {f.name for f in dataclasses.fields(WorldConfig)}
    assert fields - set(env) == set(INTERNAL_FIELDS)
    assert set(env) - fields == {"num_envs", "num_workers"}  # how envs are spread over processes
    cfg = load_config(CONF / "nav.yaml", ["env.agent_radius=0.25", "env.pitch_max_deg=45.0"])
    world = world_config(sections(cfg)["env"])
    assert (world.agent_radius, world.pitch_max_deg) == (0.25, 45.0)
    with pytest.raises(ValueError, match="agent_radius must be in"):
        world_config(sections(load_config(CONF / "nav.yaml", ["env.agent_radius=2.0"]))["env"]).validate()
    with pytest.raises(ValueError, match="max_ids"):  # internal: not a config key
        load_config(CONF / "nav.yaml", ["env.max_ids=64"])
    for k in set(env) - set(LEGACY_OPTIONS) - {"num_envs", "num_workers"}:  # the options of the first configs
        assert k in {"scenes", "interaction", "open_close", "max_steps", "camera", "reach", "move_step", "rotate_deg",
                     "look_deg"}, f"env.{k} was added after the first runs: give it its old value in LEGACY_OPTIONS"


def test_sections_split_the_mapping_section_without_popping():
    cfg = load_config(CONF / "interact_nav_voxel.yaml", ["mapping.mapper.object_voxel_size=0.03"])
    s = sections(cfg)
    assert s["mapping"] == {"enabled": True, "completeness_every": 0, "segmentation": "gt", "segmentation_model": None, "segmentation_runtime": "torch",
                            "mapper": {"frame": "object", "object_voxel_size": 0.03, "background_voxel_size": 0.05,
                                       "min_distance_world": 0.5}}
    assert "num_envs" not in s["env"] and "num_workers" not in s["env"]
    assert cfg.mapping.enabled is True and "mapper" in cfg.mapping  # the config itself is untouched
    assert sections(s) == s  # a section dict reads back to itself (what env_factory pickles)


def test_configs_saved_before_the_split_are_read_through_the_one_migration():
    """Run directories and checkpoints (the shipped ones too) hold the mapper's options flat: migrate
    moves them, and build_env's own check, which sees only today's schema, refuses them."""
    from imap.rl.migrate import migrate

    legacy = {"enabled": False, "frame": "world", "object_voxel_size": 0.03, "background_voxel_size": 0.05,
              "min_distance_world": 0.5, "completeness_every": 5}
    assert mapping_options(migrate({"mapping": legacy})["mapping"]) == {
        "enabled": False, "completeness_every": 5, "segmentation": "gt", "segmentation_model": None, "segmentation_runtime": "torch",
        "mapper": {"frame": "world", "object_voxel_size": 0.03, "background_voxel_size": 0.05, "min_distance_world": 0.5}}
    with pytest.raises(ValueError, match="unknown mapping option.*under mapping.mapper"):
        mapping_options(legacy)
    shipped = torch.load(Path(__file__).resolve().parents[1] / "imap" / "checkpoints" / "interact_nav_voxel.pt",
                         weights_only=False, map_location="cpu")["config"]
    assert "object_voxel_size" in shipped["mapping"]  # saved flat
    s = sections(migrate(shipped))
    assert s["mapping"]["enabled"] is True and s["mapping"]["mapper"]["object_voxel_size"] == 0.02


def test_no_migration_outside_the_one_place():
    """Issue 25: the old-config fixes (LEGACY_OPTIONS, LEGACY_MODEL, the flat mapper) are applied by
    imap.rl.migrate only."""
    imap_dir = Path(__file__).resolve().parents[1] / "imap"
    users = sorted(str(p.relative_to(imap_dir)) for p in imap_dir.rglob("*.py")
                   if p.name != "migrate.py" and any(w in p.read_text() for w in ("LEGACY_OPTIONS", "LEGACY_MODEL")))
    assert users == ["sim/world.py"], users  # where LEGACY_OPTIONS is defined (what the world meant)


@pytest.mark.parametrize("cfg, match", [
    ({"reward": {"alpah": 1.0}}, "unknown reward option.*alpha"),
    ({"reward": {"beta": "high"}}, "beta must be a finite number"),
    ({"mapping": {"bogus": 1}}, "unknown mapping option.*mapping.mapper"),
    ({"mapping": {"enabled": True, "mapper": {"object_voxel_siz": 0.02}}}, "unknown mapping option.*object_voxel_size"),
    ({"mapping": {"enabled": True, "mapper": {"object_voxel_size": 5.0}}}, "object_voxel_size must be in"),
    ({"env": {"scenes": "tiny_kitchen", "look_dge": 3}}, "unknown env option 'look_dge'"),
])
def test_bad_sections_fail_with_one_clear_line(cfg, match):
    with pytest.raises(ValueError, match=match):
        build_env(cfg, num_envs=1, seed=0)


def test_the_env_has_no_reward_weights():
    with pytest.raises(ValueError, match="unknown env option 'alpha'"):
        KitchenEnv({"scenes": "tiny_kitchen"}, alpha=0.5)


def test_build_env_weights_once_and_maps_with_the_configs_mapper():
    cfg = {"env": {"scenes": "tiny_kitchen", "max_steps": 8}, "reward": {"alpha": 0.5, "beta": 0.25, "voxel_gain": 0.01},
           "mapping": {"mapper": {"object_voxel_size": 0.03}}, "model": {"masked_actions": True}}
    env = build_env(cfg, num_envs=2, seed=0, exclude=TRAINING_EXCLUDE)
    try:
        assert isinstance(env.base_env, KitchenEnv) and env.base_env.cfg.max_steps == 8
        mapping = find_transform(env, PanopticMapping)
        assert mapping is not None and mapping.map_config.object_voxel_size == 0.03  # voxel_gain > 0 maps
        td = env.rollout(6)  # random actions that respect the mask (ActionMask from model.masked_actions)
        nxt = td["next"]
        torch.testing.assert_close(nxt[keys.REWARD], 0.5 * nxt[keys.NEW_INTERACTION] + 0.25 * nxt[keys.NEW_CELL]
                                   + 0.01 * nxt[keys.VOXEL_GAIN])
        assert nxt[keys.VOXEL_GAIN].sum() > 0
        assert td[keys.ACTION_MASK].gather(-1, td[keys.ACTION].unsqueeze(-1)).all()
        assert keys.DEPTH not in nxt.keys() and keys.EPISODE_REWARD in nxt.keys()
    finally:
        env.close()


def test_entry_point_options_replace_the_configs_and_factories_pickle():
    import pickle

    cfg = {"env": {"scenes": "train", "max_steps": 400}, "mapping": {"enabled": True, "completeness_every": 3}}
    factory = env_factory(cfg, num_envs=1, seed=4, env={"scenes": "tiny_kitchen", "max_steps": 5},
                          mapping={"enabled": False})
    env = pickle.loads(pickle.dumps(factory))()
    try:
        assert env.base_env.cfg.scenes == "tiny_kitchen" and env.base_env.cfg.max_steps == 5
        assert find_transform(env, PanopticMapping) is None
    finally:
        env.close()
    with pytest.raises(ValueError, match="enabled and completeness_every"):
        build_env(cfg, num_envs=1, seed=0, mapping={"object_voxel_size": 0.03})
