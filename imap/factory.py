"""The one way from config sections to a running env: a :class:`~imap.envs.KitchenEnv` and imap's
transforms, for every entry point.

Training workers and ``Trainer.evaluate`` (:mod:`imap.rl.trainer`), ``imap-eval`` jobs
(:mod:`imap.eval.runner`), ``imap-replay`` recordings (:mod:`imap.rl.record`), ``imap-train --rollout``
(:mod:`imap.cli.rollout`) and the ScanBot macro env (:mod:`imap.scanbot.global_env`) all call
:func:`build_env` with the sections of a config, so a value set in YAML reaches the same place
whatever the entry point:

==========================  =====================================================================
config section              where it acts
==========================  =====================================================================
``env`` (but ``num_envs``,  :class:`~imap.sim.world.WorldConfig` of every kitchen (checked by
``num_workers``)            :func:`~imap.envs.kitchen_env.world_config`)
``reward``                  :class:`~imap.transforms.InteractionNavigationReward`, the only place a
                            reward is weighted
``mapping.enabled``,        whether :class:`~imap.transforms.PanopticMapping` runs (also when
``mapping.completeness_``   ``reward.voxel_gain > 0``) and how often it scores completeness
``every``
``mapping.mapper``          :class:`~imap.mapping.MappingConfig` of every env's mapper (voxel sizes,
                            frame, ...)
``model.masked_actions``    ``ActionMask`` on the outermost env (random actions respect the mask)
``model.memory``,           with ``gru``, the recurrent state's ``TensorDictPrimer``
``model.memory_size``       (:func:`imap.transforms.memory_primer`): zeros of that size at reset
==========================  =====================================================================

What depends on the entry point rather than the config (how many envs, their seed, where episodes
run and for how long, recordings, keys to drop) is an argument of :func:`build_env`.

A missing section or key takes the default of the class it configures, which is the schema's:
those classes extend :mod:`imap.schema`'s options (``tests/test_factory.py``).

Layering: this module imports :mod:`imap.envs` and :mod:`imap.transforms`, so it sits above both
and below :mod:`imap.rl`, :mod:`imap.scanbot` and :mod:`imap.eval` (docs/architecture.md).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, Mapping

from torchrl.envs import TransformedEnv

from imap import keys
from imap.config import dataclass_options
from imap.envs import KitchenEnv
from imap.envs.kitchen_env import world_config
from imap.schema import MappingSection, ModelSection, RewardSection, WorldOptions, choices
from imap.transforms import make_transforms

#: Large arrays that no training step reads (the policy sees ``rgb`` and ``affordance``): dropped
#: before they reach the collector.
TRAINING_EXCLUDE = (keys.DEPTH, keys.INSTANCE, keys.T_WORLD_OBJ, keys.K, keys.T_WORLD_CAM)
_LAYOUT_KEYS = ("num_envs", "num_workers")  # how envs are spread over processes, not how one behaves


def _plain(section) -> dict:
    """A plain, resolved dict of a config section (OmegaConf or mapping); ``None`` -> ``{}``."""
    from omegaconf import Container, OmegaConf

    if section is None:
        return {}
    if isinstance(section, Container):
        section = OmegaConf.to_container(section, resolve=True)
    if not isinstance(section, Mapping):
        raise ValueError(f"a config section must be a mapping, got {section!r}")
    return {k: (OmegaConf.to_container(v, resolve=True) if isinstance(v, Container) else
                _plain(v) if isinstance(v, Mapping) else v) for k, v in section.items()}


def world_options(env_section) -> dict:
    """The ``env`` config section as :class:`~imap.sim.world.WorldConfig` options (without
    ``num_envs`` / ``num_workers``, which say how envs are spread over processes)."""
    return {k: v for k, v in _plain(env_section).items() if k not in _LAYOUT_KEYS}


def mapping_options(mapping_section) -> dict:
    """The ``mapping`` section, checked: ``{"enabled", "completeness_every", "mapper": {...}}`` (a
    config saved before the mapper's options moved to ``mapping.mapper`` is read through
    :func:`imap.rl.migrate.migrate` first, where its file is read).

    Raises:
        ValueError: for an unknown key.
    """
    m = dataclass_options(MappingSection, _plain(mapping_section), "mapping",
                          " (the mapper's own options go under mapping.mapper)")
    return {"enabled": bool(m.get("enabled", MappingSection.enabled)),
            "completeness_every": m.get("completeness_every", MappingSection.completeness_every),
            "segmentation": m.get("segmentation", MappingSection.segmentation),
            "segmentation_model": m.get("segmentation_model", MappingSection.segmentation_model),
            "segmentation_runtime": m.get("segmentation_runtime", MappingSection.segmentation_runtime),
            "mapper": _plain(m.get("mapper"))}


def sections(cfg: Mapping[str, Any] | None) -> dict:
    """The parts of a config an env is built from, checked and as plain (picklable) dicts:
    ``{"env", "reward", "mapping", "model": {"masked_actions", "memory", "memory_size"}}``. ``cfg`` is a whole config
    (``imap-train``'s, a checkpoint's) or any part of it; a missing section takes its defaults."""
    cfg = _plain(cfg)
    model = _plain(cfg.get("model"))
    memory, memories = model.get("memory", ModelSection.memory), choices(ModelSection, "memory")
    if memory not in memories:
        raise ValueError(f"model.memory must be one of {', '.join(memories)}, got {memory!r}")
    return {"env": world_options(cfg.get("env")), "reward": _plain(cfg.get("reward")),
            "mapping": mapping_options(cfg.get("mapping")),
            "model": {"masked_actions": bool(model.get("masked_actions", ModelSection.masked_actions)),
                      "memory": memory, "memory_size": model.get("memory_size", ModelSection.memory_size)}}



def build_env(cfg: Mapping[str, Any] | None = None, *, num_envs: int, seed: int, env: Mapping[str, Any] | None = None,
              mapping: Mapping[str, Any] | None = None, masked_actions: bool | None = None,
              exclude: tuple[str, ...] = (), record_dir: str | Path | None = None, mesh_every: int = 10,
              partition_scenes: bool = False, mapper: Mapping[str, Any] | None = None,
              record_label: str | None = None, video_dir: str | Path | None = None,
              video_envs: int = 1) -> TransformedEnv:
    """A KitchenEnv with imap's transforms, from the config ``cfg`` (see the module docstring).

    The chain (:func:`imap.transforms.make_transforms`, without the observation image: the policy
    builds it from ``rgb`` and ``affordance``): ``InitTracker``, ``PanopticMapping`` (when mapping
    runs), ``InteractionNavigationReward`` (the ``reward`` section), ``CoverageMetrics``,
    ``RewardSum``, ``ExcludeTransform(*exclude)``, the recurrent state's primer (``model.memory:
    gru``), ``ActionMask`` (``masked_actions``); with ``record_dir``, ``MapRecording`` before
    ``ExcludeTransform`` (each episode's frames, map and measures as a Rerun recording); with ``video_dir``, last,
    ``EpisodeVideo``.

    Args:
        cfg: a whole config or any part of it (``env``, ``reward``, ``mapping``, ``model`` sections).
        num_envs: kitchens in the env (its batch size).
        seed: seed of the env's episode seeds.
        env: env options of this entry point that replace the config's (``scenes``, ``max_steps``).
        mapping: mapping-transform options of this entry point that replace the config's
            (``enabled``, ``completeness_every``); the mapper's own options come from the config only.
        masked_actions: add ``ActionMask`` (``None``: the config's ``model.masked_actions``). Leave it
            off where a policy picks its own actions: it fails on an infeasible one.
        exclude: keys to drop at the end of the chain (e.g. :data:`TRAINING_EXCLUDE`).
        record_dir: write every episode's map there as a Rerun recording (mapping only).
        mesh_every: steps between the meshes of a recording.
        record_label: the recorded policy's name (its colour in imap's figures colours the path; the
            videos' names and banner).
        video_dir: film the episodes of the first ``video_envs`` kitchens there
            (:class:`~imap.transforms.video.EpisodeVideo`, last in the chain; one ``.webm`` per episode).
        partition_scenes: give each kitchen its own share of the scenes (:class:`~imap.envs.KitchenEnv`).
        mapper: mapper options of this entry point laid over the config's ``mapping.mapper`` (training
            workers pass :data:`imap.mapping.REWARD_ONLY`: they map only what the reward reads).

    Raises:
        ValueError: for an unknown or invalid option in any section, before any scene is built.

    Examples:
        >>> env = build_env({"env": {"scenes": "tiny_kitchen"}, "reward": {"alpha": 0.5}},  # doctest: +SKIP
        ...                 num_envs=2, seed=0)
        >>> env.rollout(3)["next", "reward"].shape                                        # doctest: +SKIP
        torch.Size([2, 3, 1])
    """
    from imap.envs.kitchen_env import check_seed

    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"build_env: num_envs must be a positive integer, got {num_envs!r}")
    check_seed(seed)
    if cfg is not None and not isinstance(cfg, Mapping):
        raise TypeError(f"build_env: cfg must be a config mapping (a whole config or its sections) or None, "
                        f"got {type(cfg).__name__}")
    s = sections(cfg)
    entry_mapping = _plain(mapping)
    bad = set(entry_mapping) - {"enabled", "completeness_every"}
    if bad:
        raise ValueError(f"build_env(mapping=...) takes enabled and completeness_every, got {sorted(bad)}")
    map_opts = {**s["mapping"], **entry_mapping}
    voxel_gain = s["reward"].get("voxel_gain", RewardSection.voxel_gain)
    runs_mapping = bool(map_opts["enabled"]) or (isinstance(voxel_gain, (int, float)) and voxel_gain > 0)
    masked = s["model"]["masked_actions"] if masked_actions is None else bool(masked_actions)
    # the transforms first: they check the reward and mapper sections before any kitchen exists
    segments, panoptic, completeness = _mapping_stage(map_opts, _plain(mapper)) if runs_mapping else (None, None, None)
    memory_size = s["model"]["memory_size"] if s["model"]["memory"] != "none" else None
    chain = make_transforms(s["reward"], observation=False, mapping=None if panoptic is None else [t for t in (segments, panoptic, completeness) if t is not None],
                            masked_actions=masked, exclude=tuple(exclude), memory_size=memory_size)
    env_opts = {**s["env"], **_plain(env)}
    _add_sources_and_sinks(chain, env_opts, (panoptic, completeness), record_dir, mesh_every, video_dir,
                           min(int(video_envs), num_envs), record_label)
    base = KitchenEnv(env_opts, num_envs=num_envs, seed=seed, partition_scenes=partition_scenes)
    return TransformedEnv(base, chain)


def _mapping_stage(map_opts: dict, mapper: dict) -> tuple:
    """``(LearnedSegments or None, PanopticMapping, MapCompleteness)`` of the mapping section (with the
    entry point's ``mapper`` options over its own); ``segmentation: learned`` loads the model file."""
    from imap.transforms.mapping import MapCompleteness, PanopticMapping  # Open3D: only when an env maps

    segmented = map_opts["segmentation"] == "learned"
    panoptic = PanopticMapping({**map_opts["mapper"], **mapper}, segmented=segmented)
    completeness = MapCompleteness(panoptic, map_opts["completeness_every"])
    segments = None
    if segmented:  # the network's instances right before the mapper reads them
        from imap.models.segmentation import Segmenter, load_segmentation_model
        from imap.models.unet import inference_net
        from imap.transforms.segmentation import LearnedSegments

        net, thresholds, _ = load_segmentation_model(map_opts["segmentation_model"])
        net = inference_net(net, map_opts["segmentation_runtime"])
        segments = LearnedSegments(Segmenter(net, thresholds, min_pixels=panoptic.map_config.min_pixels))
    return segments, panoptic, completeness


def _add_sources_and_sinks(chain, env_opts: dict, mapping: tuple, record_dir, mesh_every: int, video_dir,
                           video_envs: int, label: str | None) -> None:
    """What ``build_env``'s options add around the standard chain: the learned affordance channels
    first (``env.affordance: learned``), the map's recording after the measures (before the chain
    drops any key) and the videos last."""
    if env_opts.get("affordance", WorldOptions.affordance) == "learned":  # the network's channels before anything reads them
        from imap.models.affordance import load_affordance_model
        from imap.models.unet import inference_net
        from imap.transforms.affordance import LearnedAffordance

        world = world_config(world_options(env_opts))  # its errors first: a bad option, not a model
        net, thresholds, _ = load_affordance_model(world.affordance_model)
        net = inference_net(net, world.affordance_runtime)
        chain.insert(1, LearnedAffordance(net, thresholds, channels=world.affordances))
    if mapping[0] is not None and record_dir is not None:  # frames, meshes, OC, PC, completeness, reward
        from torchrl.envs.transforms import ExcludeTransform

        from imap.transforms.recording import MapRecording

        at = next((k for k, t in enumerate(chain) if isinstance(t, ExcludeTransform)), len(chain))
        chain.insert(at, MapRecording(*mapping, record_dir, mesh_every=mesh_every, label=label))
    if video_dir is not None:
        from imap.transforms.video import EpisodeVideo

        chain.append(EpisodeVideo(video_dir, label=label, envs=video_envs))


def env_factory(cfg: Mapping[str, Any] | None = None, **kwargs) -> partial:
    """``partial(build_env, sections(cfg), **kwargs)``: picklable, for collector worker processes
    (SAPIEN objects cannot be pickled, so workers get factories, never envs)."""
    return partial(build_env, sections(cfg), **kwargs)


def find_transform(env: TransformedEnv, cls: type):
    """The first transform of type ``cls`` in ``env``'s chain, or ``None``."""
    return next((t for t in env.transform if isinstance(t, cls)), None)
