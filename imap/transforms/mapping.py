"""``PanopticMapping``: fuse every frame into per-object TSDF submaps, as a TorchRL transform.

The mapper state (one :class:`~imap.mapping.PanopticMapper` per env) lives in the process of the
env the transform is attached to — inside a ``ParallelEnv`` worker or a collector worker when the
transform is part of the env factory — and only numbers travel through the TensorDict:

========================  ======================  ===========================================
key                       dtype, shape            meaning
========================  ======================  ===========================================
``observed_voxels``       int64 (max_ids,)        observed surface voxels of each id's submap
``completeness``          float32 (max_ids,)      fraction of each object's ground-truth mesh
                                                  within one voxel of its observed surface
                                                  (updated every ``completeness_every`` steps;
                                                  NaN for ids never evaluated)
``map_observed_voxels``   int64 (1,)              total over objects and parts
``voxel_gain``            float32 (1,)            newly observed object + part voxels this step
``object_voxel_gain``     float32 (1,)            newly observed voxels of movable objects this step (no
                                                  furniture parts: at 1 cm a door or drawer front is
                                                  thousands of voxels, an object tens to hundreds)
                                                  (the paper's direct mapping reward)
========================  ======================  ===========================================

Ids are the env's ``instance`` ids: movable objects and doors/drawers get fine object submaps,
the room and furniture coarse background submaps. A reset clears the reset envs' maps.
Optionally every episode is written to ``<record_dir>/<episode>.rrd`` with
:class:`~imap.mapping.rerun_sink.RerunSink`.
"""

from __future__ import annotations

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

_KIND = {"object": "object", "part": "part", "fixture": "background", "structure": "background"}


def scene_context(kitchen) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The kitchen's room and furniture meshes (``structure`` and ``fixture`` ids, each in its own
    frame, the ceiling left out so that the view from above looks in) and their poses, for a
    recording's static scene context (:meth:`imap.mapping.rerun_sink.RerunSink.log_scene`)."""
    h = float(kitchen.spec.wall_height)
    meshes, poses = {}, np.tile(np.eye(4), (len(kitchen.infos), 1, 1))
    for f in kitchen.infos[1:]:
        if f.kind not in ("structure", "fixture") or f.mesh_vertices is None or len(f.mesh_triangles) == 0:
            continue
        V, F, T = np.asarray(f.mesh_vertices, np.float64), np.asarray(f.mesh_triangles), np.asarray(f.T_world_obj)
        if f.kind == "structure":  # drop the ceiling: triangles wholly at or above the walls' top
            z = (V @ T[:3, :3].T + T[:3, 3])[:, 2]
            F = F[~(z[F] >= h - 1e-3).all(axis=1)]
        meshes[f.id] = (V.astype(np.float32), F)
        poses[f.id] = T
    return meshes, poses


def recording_description(label: str, scene: str, episode: int, affordances) -> str:
    """The markdown of a recording's ``description`` panel: what it holds and how to read it."""
    from imap.viz import AFFORDANCE_RGB

    colours = ", ".join(f"{a} = rgb{AFFORDANCE_RGB.get(a, (255, 255, 255))}" for a in affordances)
    return (f"### {label} on {scene}, episode {episode}\n\n"
            "imap's mapper (TSDF submaps per object, panoptic_mapping's method) fuses every frame the "
            "agent sees; this recording replays that episode.\n\n"
            "* **map**: the fused meshes of the movable objects (full colour), the room and furniture "
            "as the mapper has seen them (dimmed), the camera and its path; the thin grey lines "
            "(`world/scene`) outline the simulator's room and furniture from the first step, as a "
            "guide: they are not mapped.\n"
            f"* **affordance channels**: what the policy is told it can do at each pixel ({colours}).\n"
            "* **observed voxels**: per object and in total; **OC, PC, completeness**: objects "
            "interacted with, positions visited, mean completeness of the objects' maps against their "
            "meshes (scored every 10 steps); **reward**: per step and the episode's sum.\n"
            "* **events**: takes and puts.\n\n"
            "Scrub the `step` timeline at the bottom. Recorded by `imap-replay` / `imap-eval --record` "
            "(docs/mapping.md).")


def mapping_config(cfg: MappingConfig | Mapping[str, Any] | None) -> MappingConfig:
    """A :class:`MappingConfig` from a dataclass or a mapping (unknown keys raise ``ValueError``)."""
    if isinstance(cfg, MappingConfig):
        return cfg
    from imap.config import dataclass_options

    return MappingConfig(**dataclass_options(MappingConfig, cfg, "mapping"))


class PanopticMapping(Transform):
    """Per-object multi-TSDF mapping of the env's frames (see the module docstring for the keys).

    Args:
        config: mapper settings (:class:`~imap.mapping.MappingConfig` or a mapping of its fields).
        completeness_every: evaluate completeness against ground-truth meshes every this many
            steps (0: never; it costs a few ms per visible object).
        record_dir: write one Rerun recording per episode there (``None``: no recording).
        mesh_every: steps between mesh logs in the recording (only submaps that changed are
            re-meshed; the room and furniture every 200 steps; all at the episode end).
        record_label: the policy being recorded (its colour in imap's figures colours the trajectory).

    Examples:
        >>> from torchrl.envs import TransformedEnv                                       # doctest: +SKIP
        >>> env = TransformedEnv(KitchenEnv({"scenes": "tiny_kitchen"}), PanopticMapping())  # doctest: +SKIP
        >>> env.rollout(10)["next", "voxel_gain"].shape                                    # doctest: +SKIP
        torch.Size([1, 10, 1])
    """

    def __init__(self, config: MappingConfig | Mapping[str, Any] | None = None, completeness_every: int = 0,
                 record_dir: str | Path | None = None, mesh_every: int = 10, record_label: str | None = None):
        super().__init__(in_keys=[keys.RGB, keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM, keys.T_WORLD_OBJ],
                         out_keys=[OBSERVED_VOXELS, COMPLETENESS, MAP_OBSERVED_VOXELS, VOXEL_GAIN, OBJECT_VOXEL_GAIN])
        self.map_config = mapping_config(config)
        if not isinstance(completeness_every, int) or completeness_every < 0:
            raise ValueError(f"completeness_every must be an integer >= 0, got {completeness_every!r}")
        self.completeness_every = completeness_every
        self.record_dir = None if record_dir is None else Path(record_dir)
        self.mesh_every = int(mesh_every)
        self.record_label = record_label
        self._mappers: list[PanopticMapper] = []
        self._steps: list[int] = []
        self._completeness: list[np.ndarray] = []
        self._sinks: list = []
        self._episodes: list[int] = []
        self._last_observed: list[np.ndarray] = []
        self._last_total: list[int] = []
        self._monitors: list[CompletenessMonitor] = []  # per env: completeness of changed submaps only
        self._states: list[tuple] = []  # per env: (kitchen, ObjectStates of its ids)
        self._last_T_obj: list = []  # per env: object poses of the last mapped frame (final meshes)

    # ------------------------------------------------------------------ helpers
    def _base(self):
        env = self.parent
        if env is None:
            raise RuntimeError("PanopticMapping needs to be attached to a KitchenEnv (it reads the ground truth)")
        return env.base_env

    def _ensure(self, n: int) -> None:
        while len(self._mappers) < n:
            self._mappers.append(PanopticMapper(self.map_config))
            self._steps.append(0)
            self._completeness.append(np.full(self._base().cfg.max_ids, np.nan, dtype=np.float32))
            self._sinks.append(None)
            self._episodes.append(-1)
            self._last_observed.append(np.zeros(self._base().cfg.max_ids, dtype=np.int64))
            self._last_total.append(0)
            self._monitors.append(CompletenessMonitor(n_samples=1000))
            self._states.append((None, None))
            self._last_T_obj.append(None)

    def _start_episode(self, i: int) -> None:
        if self.record_dir is not None:  # --- recording (imap.mapping.rerun_sink.MapRecorder) ---
            from imap.mapping.rerun_sink import MapRecorder, policy_rgb

            if self._sinks[i] is not None:  # the last episode's final meshes, before its map is reset
                self._sinks[i].end(self._mappers[i], self._last_T_obj[i])
            else:
                self._sinks[i] = MapRecorder(self.record_dir, mesh_every=self.mesh_every,
                                             trajectory_color=policy_rgb(self.record_label))
        self._mappers[i].reset()
        self._last_observed[i][:] = 0  # a new map: every voxel seen from now on is new
        self._steps[i] = 0
        self._completeness[i][:] = np.nan
        self._monitors[i].reset()
        if self.record_dir is not None:
            self._episodes[i] += 1
            base = self._base()
            kitchen = base.kitchens[i]
            infos = kitchen.infos[1:]
            (sx, sy), h = kitchen.spec.size, kitchen.spec.wall_height
            who = self.record_label or "a policy"
            self._sinks[i].begin(
                f"env{i}_ep{self._episodes[i]:04d}", names={f.id: f.name for f in infos},
                kinds={f.id: _KIND[f.kind] for f in infos}, bounds=((0.0, 0.0, 0.0), (sx, sy, h)),
                title=f"{who} on {kitchen.spec.name}, episode {self._episodes[i]} (env {i})",
                description=recording_description(who, kitchen.spec.name, self._episodes[i], base.cfg.affordances),
                scene=scene_context(kitchen), affordance_names=tuple(base.cfg.affordances))

    def _map(self, td: TensorDictBase, only: list[bool] | None = None) -> TensorDictBase:
        """Integrate each env's frame (only the envs flagged in ``only``, if given: the others keep
        their last outputs, with no gain), then score and record it; write the outputs."""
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
        held = flat.get(keys.HELD_OBJECT).numpy() if keys.HELD_OBJECT in flat.keys() else np.zeros(n, np.int64)
        aff = flat.get(keys.AFFORDANCE).numpy() if self.record_dir is not None and keys.AFFORDANCE in flat.keys() else None
        observed = np.zeros((n, max_ids), dtype=np.int64)
        totals = np.zeros((n, 1), dtype=np.int64)
        gains = np.zeros((n, 1), dtype=np.float32)
        object_gains = np.zeros((n, 1), dtype=np.float32)
        for i in range(n):
            if only is not None and not only[i]:
                observed[i], totals[i, 0] = self._last_observed[i], self._last_total[i]
                continue
            kitchen = base.kitchens[i]  # the ground truth: each id's kind, pose and mesh
            frame = Frame(np.ascontiguousarray(rgb[i].transpose(1, 2, 0)), depth[i, 0], inst[i, 0], K[i], T_cam[i])
            totals[i, 0], gains[i, 0], object_gains[i, 0] = self._integrate(i, kitchen, frame, T_obj[i], observed[i])
            if self.completeness_every and self._steps[i] % self.completeness_every == 0:
                self._score(i, kitchen, T_obj[i])
            if self.record_dir is not None and self._sinks[i] is not None:
                self._record(i, frame, rgb[i], int(held[i]), observed[i], T_obj[i], None if aff is None else aff[i])
        shape = td.batch_size
        td.set(OBSERVED_VOXELS, torch.from_numpy(observed).reshape(*shape, max_ids))
        td.set(COMPLETENESS, torch.from_numpy(np.stack([self._completeness[i] for i in range(n)])).reshape(*shape, max_ids))
        td.set(MAP_OBSERVED_VOXELS, torch.from_numpy(totals).reshape(*shape, 1))
        td.set(VOXEL_GAIN, torch.from_numpy(gains).reshape(*shape, 1))
        td.set(OBJECT_VOXEL_GAIN, torch.from_numpy(object_gains).reshape(*shape, 1))
        return td

    def _integrate(self, i: int, kitchen, frame: Frame, T_world_obj: np.ndarray,
                   observed: np.ndarray) -> tuple[int, float, float]:
        """Fuse env ``i``'s frame; fills ``observed`` (per id) and returns (total observed, new voxels
        of objects and parts, new voxels of movable objects)."""
        if self._states[i][0] is not kitchen:  # ids and kinds per kitchen, poses per step
            objects = np.array([f.id for f in kitchen.infos[1:] if f.kind == "object" and f.id < observed.shape[0]],
                               dtype=np.int64)
            self._states[i] = (kitchen, ObjectStates({info.id: _KIND[info.kind] for info in kitchen.infos[1:]}), objects)
        result = self._mappers[i].integrate(frame, self._states[i][1].update(T_world_obj))
        for oid, r in result["objects"].items():
            if oid < observed.shape[0]:
                observed[oid] = r["observed_voxels"]
        objects = self._states[i][2]
        object_gain = float(np.maximum(observed[objects] - self._last_observed[i][objects], 0).sum())
        self._last_observed[i], self._last_total[i] = observed.copy(), int(result["observed_voxels"])
        self._steps[i] += 1
        return int(result["observed_voxels"]), float(result["new_voxels"]), object_gain

    def _score(self, i: int, kitchen, T_world_obj: np.ndarray) -> None:
        """Completeness of every observed object and part of env ``i`` against its ground-truth mesh
        (recomputed only for submaps that changed since their last evaluation: the same numbers)."""
        mapper = self._mappers[i]
        for info in kitchen.infos[1:]:
            if info.kind in ("object", "part") and mapper.observed_voxels(info.id) > 0:
                self._completeness[i][info.id] = self._monitors[i].update(
                    mapper, info.id, info.mesh_vertices, info.mesh_triangles, T_world_obj[info.id])

    def _record(self, i: int, frame: Frame, rgb: np.ndarray, held: int, observed: np.ndarray,
                T_world_obj: np.ndarray, affordance: np.ndarray | None = None) -> None:
        """Log env ``i``'s step to its recording (frames, the meshes of changed submaps, voxel counts)."""
        self._last_T_obj[i] = T_world_obj
        self._sinks[i].step(self._steps[i], self._mappers[i], rgb, frame.depth_m, frame.instance, frame.K,
                            frame.T_world_cam, held, {k: v for k, v in enumerate(observed.tolist()) if v}, T_world_obj,
                            affordance=affordance)

    def recording(self, env_index: int):
        """The :class:`~imap.mapping.rerun_sink.RerunSink` of env ``env_index``'s current episode, or
        ``None`` when it is not recorded (sinks at the end of the chain log their series into it)."""
        if self.record_dir is None or env_index >= len(self._sinks) or self._sinks[env_index] is None:
            return None
        sink = self._sinks[env_index].sink
        return sink if sink.active else None

    def completeness_of_objects(self, env_index: int) -> float:
        """Mean completeness of env ``env_index``'s movable objects at its last score (unseen: 0)."""
        kitchen = self._base().kitchens[env_index]
        ids = [f.id for f in kitchen.infos[1:] if f.kind == "object" and f.id < len(self._completeness[env_index])]
        if not ids:
            return float("nan")
        return float(np.nan_to_num(self._completeness[env_index][ids], nan=0.0).mean())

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
        observation_spec[OBSERVED_VOXELS] = Unbounded(B + (max_ids,), dtype=torch.int64, device=observation_spec.device)
        observation_spec[COMPLETENESS] = Unbounded(B + (max_ids,), dtype=torch.float32, device=observation_spec.device)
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
        return self._mappers

    def export_ply(self, directory: str | Path, env_index: int = 0) -> list[Path]:
        """Write the current map of env ``env_index`` as one coloured ``.ply`` per submap."""
        return self._mappers[env_index].export_ply(directory)

    def close_recordings(self) -> list[Path]:
        """Finish every open recording (with the final meshes of its map); returns their paths."""
        out = []
        for i, s in enumerate(self._sinks):
            if s is not None:
                p = s.end(self._mappers[i], self._last_T_obj[i])
                if p is not None:
                    out.append(p)
        return out
