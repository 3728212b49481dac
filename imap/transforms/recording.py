"""``MapRecording``: every episode of a mapped env as a Rerun recording, a sink after the mapping.

A side-effect transform, like :class:`~imap.transforms.rosbag.RosbagRecorder` and TorchRL's
``VideoRecorder``: it reads the step's keys and changes no key and no spec. It sits after
:class:`~imap.transforms.PanopticMapping` (whose per-env mappers it meshes), the reward and
:class:`~imap.transforms.CoverageMetrics` (whose values it logs), before any ``ExcludeTransform``:

==================  ==========================  ===============================================
key                 dtype, shape                recorded as (:class:`imap.io.rerun.RerunSink`)
==================  ==========================  ===============================================
``rgb`` ``depth``   the camera's frames         ``world/camera/*`` images, the camera's pose
``instance`` ``K``
``T_world_cam``
``T_world_obj``     float32 (max_ids, 4, 4)     object poses, the meshes' frames
``held_object``     int64 (1,)                  ``world/held_object``, the take/put events
``affordance``      uint8 (C, H, W), optional   the policy's channels over the rgb
``observed_voxels`` int64 (max_ids,)            ``metrics/observed_voxels/*``
``OC`` ``PC``       float32 (1,)                ``metrics/episode/*`` with the objects' completeness
``reward``          float32 (1,)                ``metrics/reward/*`` with ``episode_reward``
``done``            bool (1,)                   ends the episode: its final meshes, the file closed
==================  ==========================  ===============================================

Per env ``i``, episode ``k`` goes to ``<record_dir>/env<i>_ep<kkkk>.rrd`` (never over an earlier
file). A recording is finished at its episode's ``done`` step or by :meth:`close_recordings`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from imap import keys
from imap.transforms._base import reset_envs
from imap.transforms.mapping import KIND, MapCompleteness, PanopticMapping

_EPISODE = {"OC": keys.OBJECT_COVERAGE, "PC": keys.POSITION_COVERAGE}
_REWARD = {"reward": keys.REWARD, "episode": keys.EPISODE_REWARD}


def scene_context(kitchen) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The kitchen's room and furniture meshes (``structure`` and ``fixture`` ids, each in its own
    frame, the ceiling left out so that the view from above looks in) and their poses, for a
    recording's static scene context (:meth:`imap.io.rerun.RerunSink.log_scene`)."""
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


class MapRecording(Transform):
    """Record each mapped env's episodes to Rerun (see the module docstring).

    Args:
        mapping: the chain's :class:`~imap.transforms.PanopticMapping` (its per-env mappers).
        completeness: the chain's :class:`~imap.transforms.MapCompleteness` (the objects' mean
            completeness series; ``None``: not recorded).
        record_dir: where the ``.rrd`` files go.
        mesh_every: steps between mesh logs (only submaps that changed are re-meshed; the room and
            furniture every 200 steps; all at the episode's end).
        label: the policy being recorded (its colour in imap's figures colours the trajectory).
    """

    def __init__(self, mapping: PanopticMapping, completeness: MapCompleteness | None, record_dir: str | Path,
                 mesh_every: int = 10, label: str | None = None):
        if not isinstance(mapping, PanopticMapping):
            raise TypeError(f"MapRecording needs the chain's PanopticMapping, got {type(mapping).__name__}")
        if completeness is not None and not isinstance(completeness, MapCompleteness):
            raise TypeError(f"MapRecording's completeness is the chain's MapCompleteness or None, "
                            f"got {type(completeness).__name__}")
        super().__init__(in_keys=[], out_keys=[])
        self.completeness = completeness
        from imap.io.rerun import MapRecorder

        MapRecorder(record_dir, mesh_every=mesh_every)  # its option errors now, before any episode
        self.mapping, self.record_dir, self.mesh_every, self.label = mapping, Path(record_dir), int(mesh_every), label
        self._recorders: list = []
        self._episodes: list[int] = []
        self._last_T_obj: list = []  # per env: object poses of the last recorded step (the final meshes)
        self._last_path: list[Path | None] = []  # per env: its last finished recording

    def _ensure(self, n: int) -> None:
        # imported here: rerun loads only where something is recorded (not in every env worker)
        from imap.io.rerun import MapRecorder, policy_rgb

        while len(self._recorders) < n:
            self._recorders.append(MapRecorder(self.record_dir, mesh_every=self.mesh_every,
                                               trajectory_color=policy_rgb(self.label)))
            self._episodes.append(-1)
            self._last_T_obj.append(None)
            self._last_path.append(None)

    def _end(self, i: int) -> None:
        rec = self._recorders[i]
        if rec.sink.active:
            path = rec.end(self.mapping.mappers[i], self._last_T_obj[i])
            self._last_path[i] = path if path is not None else self._last_path[i]

    def _begin(self, i: int) -> None:
        self._end(i)
        self._episodes[i] += 1
        base = self.parent.base_env
        kitchen, ep = base.kitchens[i], self._episodes[i]
        infos = kitchen.infos[1:]
        (sx, sy), h = kitchen.spec.size, kitchen.spec.wall_height
        who = self.label or "a policy"
        self._recorders[i].begin(
            f"env{i}_ep{ep:04d}", names={f.id: f.name for f in infos}, kinds={f.id: KIND[f.kind] for f in infos},
            bounds=((0.0, 0.0, 0.0), (sx, sy, h)), title=f"{who} on {kitchen.spec.name}, episode {ep} (env {i})",
            description=recording_description(who, kitchen.spec.name, ep, base.cfg.affordances),
            scene=scene_context(kitchen), affordance_names=tuple(base.cfg.affordances))

    @staticmethod
    def _column(td: TensorDictBase, key: str, n: int) -> np.ndarray | None:
        v = td.get(key, None)
        return None if v is None else v.reshape(n, -1)[:, 0].detach().cpu().numpy().astype(np.float64)

    def _record(self, td: TensorDictBase, only: list[bool] | None = None, series: bool = True) -> None:
        from imap.io.rerun import ENTITY_EPISODE, ENTITY_REWARD

        flat = td.reshape(-1) if td.batch_dims else td.unsqueeze(0)
        n = flat.shape[0]
        get = {k: flat.get(k).numpy() for k in (keys.RGB, keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM,
                                                keys.T_WORLD_OBJ, keys.OBSERVED_VOXELS)}
        held = flat.get(keys.HELD_OBJECT).numpy() if keys.HELD_OBJECT in flat.keys() else np.zeros(n, np.int64)
        aff = flat.get(keys.AFFORDANCE).numpy() if keys.AFFORDANCE in flat.keys() else None
        done = self._column(flat, keys.DONE, n)
        episode = {name: self._column(flat, k, n) for name, k in _EPISODE.items()} if series else {}
        reward = {name: self._column(flat, k, n) for name, k in _REWARD.items()} if series else {}
        for i in range(n):
            rec = self._recorders[i]
            if (only is not None and not only[i]) or not rec.sink.active:
                continue
            T_obj = get[keys.T_WORLD_OBJ][i].astype(np.float64)
            self._last_T_obj[i] = T_obj
            step = self.mapping.steps(i)
            rec.step(step, self.mapping.mappers[i], get[keys.RGB][i], get[keys.DEPTH][i, 0], get[keys.INSTANCE][i, 0],
                     get[keys.K][i].astype(np.float64), get[keys.T_WORLD_CAM][i].astype(np.float64), int(held[i]),
                     {k: v for k, v in enumerate(get[keys.OBSERVED_VOXELS][i].tolist()) if v}, T_obj,
                     affordance=None if aff is None else aff[i])
            if series:
                values = {name: col[i] for name, col in episode.items() if col is not None}
                if self.completeness is not None:
                    values["completeness"] = self.completeness.completeness_of_objects(i)
                rec.sink.log_scalars(step, values, root=ENTITY_EPISODE)
                rec.sink.log_scalars(step, {name: col[i] for name, col in reward.items() if col is not None},
                                     root=ENTITY_REWARD)
            if done is not None and done[i]:
                self._end(i)

    # ------------------------------------------------------------------ Transform hooks
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._ensure(max(1, int(np.prod(next_tensordict.batch_size))))
        self._record(next_tensordict)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n, mask, starting = reset_envs(tensordict, tensordict_reset)
        self._ensure(n)
        for i in starting:
            self._begin(i)
        self._record(tensordict_reset, only=mask, series=False)  # the reset frame: no reward, no measures yet
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # offline data has no recording

    def close_recordings(self) -> list[Path]:
        """Finish every open recording (with the final meshes of its map); returns the last recording of
        each env."""
        for i in range(len(self._recorders)):
            self._end(i)
        return [p for p in self._last_path if p is not None]
