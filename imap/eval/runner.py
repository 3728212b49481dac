"""Run one evaluation job — one policy, one scene, a batch of episodes — and return per-step arrays.

A job owns its env (``num_envs`` = episodes of that scene, all run side by side), built by
:func:`imap.factory.build_env` like every env of imap, so jobs are independent and can run in worker
processes. The env's episode seeds come from a seed derived from
(evaluation seed, scene) only, so every policy sees the same episodes: same object placement, same
start pose (a paired comparison).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from imap import faults, keys
from imap.eval.policies import PolicySpec, build_policy
from imap.factory import build_env, find_transform


@dataclass(frozen=True)
class Job:
    """One policy on one scene for ``episodes`` episodes of ``steps`` steps.

    Attributes:
        config: the config sections the env is built from (``env``, ``reward``, ``mapping``, as in
            ``conf/base.yaml``; missing ones take their defaults): the mapper's options
            (``mapping.mapper``, e.g. the voxel sizes) and the reward weights act from here. The
            policy's env options, the scene, ``steps`` and the two mapping switches below override it.
        mapping: run :class:`~imap.transforms.PanopticMapping` (observed voxels per object id).
        completeness_every: steps between completeness evaluations (mapping only; 0: never).
        record_dir: write each episode's map as a Rerun recording there (mapping only).
        mesh_every: steps between the meshes logged to a recording (marching cubes is the
            expensive part of recording).
        video_dir: film the first ``video_episodes`` episodes there (``.webm``, rgb beside the
            affordance channels; :class:`~imap.transforms.video.EpisodeVideo`).
        keep_points: ids to evaluate at the end of each episode (and whose observed points and
            ground-truth meshes to return for episode 0): object/fixture names (``"Apple_1"``,
            ``"bookcase_1"``) or ``("*objects",)`` for every movable object.
    """

    policy: PolicySpec
    scene: str
    episodes: int
    steps: int
    seed: int
    mapping: bool = False
    completeness_every: int = 0
    record_dir: str | None = None
    keep_points: tuple[str, ...] = ()
    config: dict = field(default_factory=dict)
    mesh_every: int = 50
    video_dir: str | None = None
    video_episodes: int = 0

    @property
    def env_seed(self) -> int:
        """Seed of the env's episode-seed generator: depends on the evaluation seed and the scene only."""
        return zlib.crc32(f"{self.seed}/{self.scene}".encode()) & 0x7FFFFFFF

    @property
    def total_steps(self) -> int:
        return self.episodes * self.steps


def _ids_table(kitchen) -> list[dict]:
    return [{"id": info.id, "name": info.name, "category": info.category, "kind": info.kind,
             "pickupable": bool(info.pickupable)} for info in kitchen.infos[1:]]


def _job_env(job: Job):
    """The job's env: the policies sample their own actions (masking them as they were trained), so
    no ``ActionMask``; recordings and videos carry the policy's name (and its colour)."""
    return build_env(job.config, num_envs=int(job.episodes), seed=job.env_seed,
                     env={**job.policy.env, "scenes": job.scene, "max_steps": int(job.steps)},
                     mapping={"enabled": bool(job.mapping), "completeness_every": int(job.completeness_every)},
                     masked_actions=False, record_dir=None if job.record_dir is None else Path(job.record_dir),
                     mesh_every=int(job.mesh_every), record_label=job.policy.label,
                     video_dir=None if job.video_dir is None or job.video_episodes < 1 else Path(job.video_dir),
                     video_envs=max(1, int(job.video_episodes)))


def run_job(job: Job, progress=None) -> dict:
    """Run ``job``; returns numpy arrays indexed ``[episode, step]`` (step 0 = after the first action).

    Keys: ``object_coverage``, ``position_coverage`` (E, T) float32; ``actions`` (E, T) int16, the
    ``action_mask`` (E, T, A) bool it was chosen under and ``action_success`` (E, T) bool, with
    ``action_names``; ``interactable``, ``reachable``
    (E,) int; ``episode_seeds`` (E,); ``ids`` (a list per episode of id tables); with mapping:
    ``observed_voxels`` (E, T, max_ids) int32, ``completeness`` (E, T, max_ids) float16 (NaN until
    evaluated), ``recordings`` (paths), ``points`` ({id: (N, 3)} observed voxel centres of episode 0),
    ``gt`` ({id: (V, F) ground-truth mesh} of episode 0), both in the object's frame, ``final`` (per episode
    {id: completeness, accuracy, observed voxels at the end}, any kind of id, furniture included);
    ``interacted`` (E, max_ids) bool: ids the agent took (or opened) during the episode;
    ``scene_metrics`` (per episode: SC, OQ, see :mod:`imap.eval.scene_metrics`; mapping only).
    ``progress(n)`` is called with the number of steps done since the last call.
    """
    from imap.transforms import MapRecording, PanopticMapping
    from imap.transforms.video import EpisodeVideo

    env = _job_env(job)
    base = env.base_env
    mapping = find_transform(env, PanopticMapping)
    E, T = int(job.episodes), int(job.steps)
    n_act = len(base.actions)
    out = {"object_coverage": np.zeros((E, T), np.float32), "position_coverage": np.zeros((E, T), np.float32),
           "actions": np.zeros((E, T), np.int16), "action_mask": np.zeros((E, T, n_act), bool),
           "action_success": np.zeros((E, T), bool), "action_names": list(base.actions)}
    if mapping is not None:
        max_ids = base.cfg.max_ids
        out["observed_voxels"] = np.zeros((E, T, max_ids), np.int32)
        out["completeness"] = np.full((E, T, max_ids), np.nan, np.float16)
    try:
        policy = build_policy(job.policy, env, seed=job.env_seed + 1)
        with torch.no_grad():
            td = env.reset()
            policy.reset()
            out["episode_seeds"] = np.array([w.episode_seed for w in base.worlds], np.int64)
            out["ids"] = [_ids_table(k) for k in base.kitchens]
            out["interactable"] = np.array([w.interactable for w in base.worlds], np.int64)
            out["reachable"] = np.array([k.grid.num_reachable for k in base.kitchens], np.int64)
            pending = 0
            for t in range(T):
                out["action_mask"][:, t] = td.get(keys.ACTION_MASK).reshape(E, n_act).numpy()
                action = policy.act(td)
                out["actions"][:, t] = action.reshape(E).numpy()
                td.set(keys.ACTION, action)
                td = env.step(td).get("next")
                if t == 0:
                    faults.point("eval.step")
                out["action_success"][:, t] = td.get(keys.ACTION_SUCCESS).reshape(E).numpy()
                out["object_coverage"][:, t] = td.get(keys.OBJECT_COVERAGE).reshape(E).numpy()
                out["position_coverage"][:, t] = td.get(keys.POSITION_COVERAGE).reshape(E).numpy()
                if mapping is not None:
                    out["observed_voxels"][:, t] = td.get(keys.OBSERVED_VOXELS).reshape(E, -1).numpy()
                    out["completeness"][:, t] = td.get(keys.COMPLETENESS).reshape(E, -1).numpy()
                pending += E
                if progress is not None and (pending >= 64 or t == T - 1):
                    progress(pending)
                    pending = 0
        ids_max = base.cfg.max_ids
        out["interacted"] = np.zeros((E, ids_max), bool)
        for i, w in enumerate(base.worlds):
            out["interacted"][i, : len(w.interacted)] = w.interacted
        if mapping is not None:
            from imap.eval.scene_metrics import scene_metrics

            out.update(_final_geometry(job, base, mapping))
            # a segmented map under ground-truth ids (objects only: its furniture is one background
            # submap, so its SC counts the objects alone; OQ is the objects' as for any map)
            out["scene_metrics"] = [scene_metrics(k, mapping.scored(e)) for e, k in enumerate(base.kitchens)]
            recording = find_transform(env, MapRecording)
            out["recordings"] = [] if recording is None else [str(p) for p in recording.close_recordings()]
        video = find_transform(env, EpisodeVideo)
        if video is not None:
            out["videos"] = [str(p) for p in video.close_videos()]
    finally:
        env.close()
    return out


def _kept(job: Job, kitchen) -> list:
    if job.keep_points == ("*objects",):
        return [i for i in kitchen.infos[1:] if i.kind == "object"]
    return [kitchen.info(n) for n in job.keep_points]


def _final_geometry(job: Job, base, mapping) -> dict:
    """Final completeness/accuracy of the kept ids in every episode; observed points and
    ground-truth meshes of episode 0, both in each object's frame."""
    from imap.mapping.metrics import to_object_frame, evaluate_object

    points, gt, final = {}, {}, []
    if not job.keep_points:
        return {"points": points, "gt": gt, "final": final}
    for e, kitchen in enumerate(base.kitchens):
        mapper = mapping.scored(e)  # the ground-truth ids' submaps (of a segmentation: each object's best)
        per = {}
        for info in _kept(job, kitchen):
            T = info.T_world_obj
            per[info.id] = evaluate_object(mapper, info.id, info.mesh_vertices, info.mesh_triangles, T, n_samples=4000)
            if e == 0:  # in the object's frame, as the metrics compare them
                gt[info.id] = (np.asarray(info.mesh_vertices, np.float32), np.asarray(info.mesh_triangles, np.int32))
                sm = mapper.submaps.get(info.id)
                points[info.id] = (np.zeros((0, 3), np.float32) if sm is None else
                                   to_object_frame(sm.observed_points(), sm.T_world_submap, T).astype(np.float32))
        final.append(per)
    return {"points": points, "gt": gt, "final": final}
