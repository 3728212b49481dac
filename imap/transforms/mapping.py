"""``PanopticMapping``: fuse every frame into per-object TSDF submaps, as a TorchRL transform.

The mapper state (one :class:`~imap.mapping.PanopticMapper` per env) lives in the process of the
env the transform is attached to — inside a ``ParallelEnv`` worker or a collector worker when the
transform is part of the env factory — and only numbers travel through the TensorDict:

========================  ======================  ===========================================
key                       dtype, shape            meaning
========================  ======================  ===========================================
``observed_voxels``       int64 (max_ids,)        observed surface voxels of each id's submap
``map_observed_voxels``   int64 (1,)              total over objects and parts
``voxel_gain``            float32 (1,)            newly observed object + part voxels this step
``object_voxel_gain``     float32 (1,)            newly observed voxels of movable objects this step (no
                                                  furniture parts: at 1 cm a door or drawer front is
                                                  thousands of voxels, an object tens to hundreds)
                                                  (the paper's direct mapping reward)
========================  ======================  ===========================================

Ids are the env's ``instance`` ids: movable objects and doors/drawers get fine object submaps,
the room and furniture coarse background submaps. A reset clears the reset envs' maps. The transform
only maps: scoring its maps against the ground truth is :class:`MapCompleteness`'s job (``completeness``,
right after it), recording them :class:`~imap.transforms.recording.MapRecording`'s, a sink later in
the chain.

With ``segmented=True`` the ids come from a segmentation instead (``segments``, written by
:class:`~imap.transforms.segmentation.LearnedSegments` before it): each env's mapper is a
:class:`~imap.mapping.segmented.SegmentingMapper` (world frame) that tracks the frame's anonymous
segments into lasting submaps; ``observed_voxels`` per ground-truth id and :class:`MapCompleteness`
then read its :meth:`~imap.mapping.segmented.SegmentingMapper.scored` view (each object's best
submap), and the gains count every object submap's new voxels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms._base import reset_envs
from imap.keys import COMPLETENESS, MAP_OBSERVED_VOXELS, OBJECT_VOXEL_GAIN, OBSERVED_VOXELS, VOXEL_GAIN
from imap.mapping import Frame, MappingConfig, ObjectStates, PanopticMapper
from imap.mapping.metrics import CompletenessMonitor
from imap.mapping.segmented import SegmentingMapper

#: the mapper's submap kind of each ground-truth kind
KIND = {"object": "object", "part": "part", "fixture": "background", "structure": "background"}


def mapping_config(cfg: MappingConfig | Mapping[str, Any] | None) -> MappingConfig:
    """A :class:`MappingConfig` from a dataclass or a mapping (unknown keys raise ``ValueError``)."""
    if isinstance(cfg, MappingConfig):
        return cfg
    from imap.config import dataclass_options

    return MappingConfig(**dataclass_options(MappingConfig, cfg, "mapping"))


@dataclass(eq=False)
class _EnvMap:
    """One env's mapping state: its mapper and what the last frame left."""

    mapper: PanopticMapper
    last_observed: np.ndarray  # int64 (max_ids,): observed voxels per id after the last frame
    steps: int = 0  # frames fused into the current map
    last_total: int = 0
    kitchen: Any = None  # the kitchen the ids below belong to
    states: ObjectStates | None = None
    objects: np.ndarray | None = None  # ids of its movable objects


class PanopticMapping(Transform):
    """Per-object multi-TSDF mapping of the env's frames (see the module docstring for the keys).

    Args:
        config: mapper settings (:class:`~imap.mapping.MappingConfig` or a mapping of its fields).
        segmented: map the ``segments`` of a segmentation, not the simulator's ``instance`` ids
            (module docstring; needs ``frame: world``).

    Examples:
        >>> from torchrl.envs import TransformedEnv                                       # doctest: +SKIP
        >>> env = TransformedEnv(KitchenEnv({"scenes": "tiny_kitchen"}), PanopticMapping())  # doctest: +SKIP
        >>> env.rollout(10)["next", "voxel_gain"].shape                                    # doctest: +SKIP
        torch.Size([1, 10, 1])
    """

    def __init__(self, config: MappingConfig | Mapping[str, Any] | None = None, segmented: bool = False):
        in_keys = [keys.RGB, keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM, keys.T_WORLD_OBJ]
        super().__init__(in_keys=in_keys + ([keys.SEGMENTS] if segmented else []),
                         out_keys=[OBSERVED_VOXELS, MAP_OBSERVED_VOXELS, VOXEL_GAIN, OBJECT_VOXEL_GAIN])
        self.map_config = mapping_config(config)
        self.segmented = bool(segmented)
        if self.segmented and self.map_config.frame != "world":
            raise ValueError("mapping.segmentation: learned needs mapping.mapper.frame: world (a predicted "
                             f"segment has no object pose), got {self.map_config.frame!r}")
        self._envs: list[_EnvMap] = []

    # ------------------------------------------------------------------ helpers
    def _base(self):
        env = self.parent
        if env is None:
            raise RuntimeError("PanopticMapping needs to be attached to a KitchenEnv (it reads the ground truth)")
        return env.base_env

    def _ensure(self, n: int) -> None:
        max_ids = self._base().cfg.max_ids if len(self._envs) < n else 0
        while len(self._envs) < n:
            mapper = (SegmentingMapper(self.map_config, first_id=max_ids) if self.segmented
                      else PanopticMapper(self.map_config))
            self._envs.append(_EnvMap(mapper, np.zeros(max_ids, dtype=np.int64)))

    def _start_episode(self, i: int) -> None:
        e = self._envs[i]
        e.mapper.reset()
        e.last_observed[:] = 0  # a new map: every voxel seen from now on is new
        e.steps = 0

    def _map(self, td: TensorDictBase, only: list[bool] | None = None) -> TensorDictBase:
        """Integrate each env's frame (only the envs flagged in ``only``, if given: the others keep
        their last outputs, with no gain); write the outputs."""
        base = self._base()
        flat = td.reshape(-1) if td.batch_dims else td.unsqueeze(0)
        n = flat.shape[0]
        self._ensure(n)
        max_ids = base.cfg.max_ids
        rgb = flat.get(keys.RGB).numpy()
        depth = flat.get(keys.DEPTH).numpy()
        inst = flat.get(keys.INSTANCE).numpy()
        K = flat.get(keys.K).numpy().astype(np.float64)
        T_cam = flat.get(keys.T_WORLD_CAM).numpy().astype(np.float64)
        T_obj = flat.get(keys.T_WORLD_OBJ).numpy().astype(np.float64)
        segments = flat.get(keys.SEGMENTS).numpy() if self.segmented else None
        observed = np.zeros((n, max_ids), dtype=np.int64)
        totals = np.zeros((n, 1), dtype=np.int64)
        gains = np.zeros((n, 1), dtype=np.float32)
        object_gains = np.zeros((n, 1), dtype=np.float32)
        for i in range(n):
            e = self._envs[i]
            if only is not None and not only[i]:
                observed[i], totals[i, 0] = e.last_observed, e.last_total
                continue
            kitchen = base.kitchens[i]  # the ground truth: each id's kind, pose and mesh
            frame = Frame(np.ascontiguousarray(rgb[i].transpose(1, 2, 0)), depth[i, 0], inst[i, 0], K[i], T_cam[i])
            totals[i, 0], gains[i, 0], object_gains[i, 0] = self._integrate(
                e, kitchen, frame, T_obj[i], observed[i], None if segments is None else segments[i, 0])
        shape = td.batch_size
        td.set(OBSERVED_VOXELS, torch.from_numpy(observed).reshape(*shape, max_ids))
        td.set(MAP_OBSERVED_VOXELS, torch.from_numpy(totals).reshape(*shape, 1))
        td.set(VOXEL_GAIN, torch.from_numpy(gains).reshape(*shape, 1))
        td.set(OBJECT_VOXEL_GAIN, torch.from_numpy(object_gains).reshape(*shape, 1))
        return td

    @staticmethod
    def _integrate(e: _EnvMap, kitchen, frame: Frame, T_world_obj: np.ndarray, observed: np.ndarray,
                   segments: np.ndarray | None = None) -> tuple[int, float, float]:
        """Fuse an env's frame; fills ``observed`` (per id) and returns (total observed, new voxels
        of objects and parts, new voxels of movable objects)."""
        if e.kitchen is not kitchen:  # ids and kinds per kitchen, poses per step
            e.kitchen = kitchen
            e.objects = np.array([f.id for f in kitchen.infos[1:] if f.kind == "object" and f.id < observed.shape[0]],
                                 dtype=np.int64)
            e.states = ObjectStates({info.id: KIND[info.kind] for info in kitchen.infos[1:]})
        if segments is not None:  # a segmentation's ids: per ground-truth id through the scored view
            result = e.mapper.integrate(frame, e.states.update(T_world_obj), segments)
            view = e.mapper.scored()
            for gid in e.objects.tolist():
                observed[gid] = view.observed_voxels(gid)
            e.last_observed, e.last_total = observed.copy(), int(result["observed_voxels"])
            e.steps += 1
            return int(result["observed_voxels"]), float(result["new_voxels"]), float(result["new_voxels"])
        result = e.mapper.integrate(frame, e.states.update(T_world_obj))
        for oid, r in result["objects"].items():
            if oid < observed.shape[0]:
                observed[oid] = r["observed_voxels"]
        object_gain = float(np.maximum(observed[e.objects] - e.last_observed[e.objects], 0).sum())
        e.last_observed, e.last_total = observed.copy(), int(result["observed_voxels"])
        e.steps += 1
        return int(result["observed_voxels"]), float(result["new_voxels"]), object_gain

    def steps(self, env_index: int) -> int:
        """Frames env ``env_index``'s current map has fused (its reset frame is frame 1)."""
        return self._envs[env_index].steps

    # ------------------------------------------------------------------ Transform hooks
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._map(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n, mask, starting = reset_envs(tensordict, tensordict_reset)
        self._ensure(n)
        for i in starting:
            self._start_episode(i)
        # only the reset envs get a new frame; the others' last frame is already fused
        return self._map(tensordict_reset, only=mask)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        B = tuple(observation_spec.shape)
        max_ids = self._base().cfg.max_ids
        if self.segmented and keys.SEGMENTS not in observation_spec.keys():
            raise ValueError("PanopticMapping(segmented=True) needs the segments key: put LearnedSegments before it")
        observation_spec[OBSERVED_VOXELS] = Unbounded(B + (max_ids,), dtype=torch.int64, device=observation_spec.device)
        observation_spec[MAP_OBSERVED_VOXELS] = Unbounded(B + (1,), dtype=torch.int64, device=observation_spec.device)
        observation_spec[VOXEL_GAIN] = Unbounded(B + (1,), dtype=torch.float32, device=observation_spec.device)
        observation_spec[OBJECT_VOXEL_GAIN] = Unbounded(B + (1,), dtype=torch.float32, device=observation_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("PanopticMapping keeps per-env map state: use it inside a TransformedEnv, not on stored data")

    # ------------------------------------------------------------------ outputs
    @property
    def mappers(self) -> list[PanopticMapper]:
        """The per-env mappers (this process)."""
        return [e.mapper for e in self._envs]

    def scored(self, env_index: int):
        """What the completeness metrics read of env ``env_index``'s map: its mapper, or with
        ``segmented`` the mapper's :meth:`~imap.mapping.segmented.SegmentingMapper.scored` view
        under ground-truth ids."""
        mapper = self._envs[env_index].mapper
        return mapper.scored() if self.segmented else mapper

    def export_ply(self, directory: str | Path, env_index: int = 0) -> list[Path]:
        """Write the current map of env ``env_index`` as one coloured ``.ply`` per submap."""
        return self._envs[env_index].mapper.export_ply(directory)


class MapCompleteness(Transform):
    """``completeness`` (float32 (max_ids,)): the fraction of each object's and part's ground-truth
    mesh within one voxel of its observed surface in the chain's :class:`PanopticMapping`, scored every
    ``every`` mapped frames (0: never; a few ms per visible object, and only submaps that changed since
    their last score are scored again: the same numbers); NaN for ids never scored. Sits right after
    the mapping; a reset clears the reset envs' scores.

    Args:
        mapping: the chain's :class:`PanopticMapping` (its per-env maps and frame counts).
        every: frames between scores.
    """

    def __init__(self, mapping: PanopticMapping, every: int = 0):
        if not isinstance(mapping, PanopticMapping):
            raise TypeError(f"MapCompleteness needs the chain's PanopticMapping, got {type(mapping).__name__}")
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError(f"completeness_every must be an integer >= 0, got {every!r}")
        super().__init__(in_keys=[keys.T_WORLD_OBJ], out_keys=[COMPLETENESS])
        self.mapping, self.every = mapping, every
        self._scores: list[np.ndarray] = []  # per env: float32 (max_ids,), NaN: never scored
        self._monitors: list[CompletenessMonitor] = []  # per env: completeness of changed submaps only

    def _ensure(self, n: int) -> None:
        while len(self._scores) < n:
            self._scores.append(np.full(self.parent.base_env.cfg.max_ids, np.nan, dtype=np.float32))
            self._monitors.append(CompletenessMonitor(n_samples=1000))

    def _score(self, td: TensorDictBase, only: list[bool] | None = None) -> TensorDictBase:
        base = self.parent.base_env
        flat = td.reshape(-1) if td.batch_dims else td.unsqueeze(0)
        n = flat.shape[0]
        self._ensure(n)
        if self.every:
            T_obj = flat.get(keys.T_WORLD_OBJ).numpy().astype(np.float64)
            for i in range(n):
                if (only is not None and not only[i]) or self.mapping.steps(i) % self.every:
                    continue
                mapper = self.mapping.scored(i)
                for info in base.kitchens[i].infos[1:]:
                    if info.kind in ("object", "part") and mapper.observed_voxels(info.id) > 0:
                        self._scores[i][info.id] = self._monitors[i].update(
                            mapper, info.id, info.mesh_vertices, info.mesh_triangles, T_obj[i][info.id])
        td.set(COMPLETENESS, torch.from_numpy(np.stack(self._scores[:n])).reshape(*td.batch_size, -1))
        return td

    def completeness_of_objects(self, env_index: int) -> float:
        """Mean completeness of env ``env_index``'s movable objects at its last score (unseen: 0)."""
        kitchen, scores = self.parent.base_env.kitchens[env_index], self._scores[env_index]
        ids = [f.id for f in kitchen.infos[1:] if f.kind == "object" and f.id < len(scores)]
        if not ids:
            return float("nan")
        return float(np.nan_to_num(scores[ids], nan=0.0).mean())

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._score(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n, mask, starting = reset_envs(tensordict, tensordict_reset)
        self._ensure(n)
        for i in starting:
            self._scores[i][:] = np.nan
            self._monitors[i].reset()
        return self._score(tensordict_reset, only=mask)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        max_ids = self.parent.base_env.cfg.max_ids
        observation_spec[COMPLETENESS] = Unbounded(tuple(observation_spec.shape) + (max_ids,), dtype=torch.float32,
                                                   device=observation_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("MapCompleteness scores live maps: use it inside a TransformedEnv, not on stored data")
