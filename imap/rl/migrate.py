"""The one migration of saved configs: a config written by an earlier imap (a run directory's
``config.yaml``, a checkpoint's ``config``, an evaluation shard's) in today's schema, meaning what it
meant when it was saved.

Applied only where such a file is read (:func:`imap.rl.rundir.resume_config`,
:func:`imap.rl.checkpoint.policy_config` and :func:`~imap.rl.checkpoint.check_same_network`, the
evaluation shards' pairing in :mod:`imap.eval.protocols`); everything downstream of those readers —
:func:`imap.factory.build_env` on every env build included — sees today's schema only.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

#: ``model`` options added after the first runs, with the values the network of those runs had.
LEGACY_MODEL = {"memory": "none", "memory_size": 256, "arch": "imap"}


def migrate(saved: Mapping[str, Any]) -> dict:
    """``saved`` (a plain config dict, whole or any of its sections) in today's schema (a new dict):

    * ``env`` options it predates get their old values (:data:`imap.sim.world.LEGACY_OPTIONS`);
    * ``model`` options it predates get the values its network had (:data:`LEGACY_MODEL`);
    * the mapper's options, once beside ``mapping.enabled``, move to ``mapping.mapper``;
    * ``mapping.segmentation`` is ``gt`` (before it existed the mapper read the simulator's masks);
    * ``reward.voxel_key`` is ``voxel_gain`` (before it existed the gain counted every voxel);
    * ``train.adapt_threads`` is true (before it existed every update adapted its threads to the load).

    A config of today's schema comes back equal to itself.
    """
    import dataclasses

    from imap.mapping import MappingConfig
    from imap.sim.world import LEGACY_OPTIONS

    cfg = copy.deepcopy(dict(saved))
    cfg["env"] = {**LEGACY_OPTIONS, **dict(cfg.get("env") or {})}
    if "model" in cfg:
        cfg["model"] = {**LEGACY_MODEL, **dict(cfg.get("model") or {})}
    if "mapping" in cfg:
        m = dict(cfg.get("mapping") or {})
        mapper_fields = {f.name for f in dataclasses.fields(MappingConfig)}
        flat = {k: m.pop(k) for k in list(m) if k in mapper_fields}
        if flat or "mapper" in m:
            m["mapper"] = {**flat, **dict(m.get("mapper") or {})}
        cfg["mapping"] = {"segmentation": "gt", "segmentation_model": None, "segmentation_runtime": "torch", **m}  # before 2026-12-23: the GT masks
    if "reward" in cfg:
        cfg["reward"] = {"voxel_key": "voxel_gain", **dict(cfg.get("reward") or {})}
    if "train" in cfg:
        cfg["train"] = {"adapt_threads": True, **dict(cfg.get("train") or {})}  # before 2026-12-23 15:20
    return cfg
