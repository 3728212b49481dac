"""The visibility ceiling (``imap-eval ceiling``): how much of each movable object's surface any agent
could see by looking alone, and how much with interaction — the most a policy's map can reach.

For every movable object of an episode's *initial* world (the same episodes as the other protocols:
same evaluation seed, same scene, same episode seeds), on the ground-truth surface samples the
completeness metric uses (:class:`~imap.mapping.metrics.CompletenessMonitor`'s: 1000 area-weighted
samples, seed 0):

``looking``
    the share of samples seen from some reachable pose (:class:`imap.sim.visibility.PoseSet`: every
    reachable cell x every heading x every pitch), occluded by everything in the scene — room,
    furniture, closed doors and drawers, the other objects — with a depth in the mapper's range
    (``depth_min_m`` .. ``depth_max_m``).
``interaction``
    the share seen in at least one of: the initial world (``looking``); the initial world without
    the other movable objects (``clear``: every occluder taken away); in the hand (``hand``: the
    object held as ``take`` holds it — upright, ``0.5 m + r`` ahead of and 0.3 m below the camera —
    from each heading it can be taken from, seen at every pitch); put once (``put``: standing upright
    at the centre of each of the three largest open receptacle surfaces of the kitchen, at four
    yaws, seen from every reachable pose with the other objects gone).

A sample counts as seen when it lies within one object voxel (``mapping.mapper.object_voxel_size``,
the completeness metric's threshold) of a sample that a ray reached — as completeness counts a
sample within one voxel of an observed voxel.

Why ``interaction`` bounds what an agent can reach: the agent sees only from the poses it visits
(the ceiling: from all of them, with no step budget); removing every other object is the most an
agent can do to the occluders (moving them only puts them in the way elsewhere, and removing an
occluder never hides anything); the hand and put views take the union over every heading and yaw
an agent could choose. It ignores the image resolution (a surface seen under one pixel counts) and
the mapper's own losses (fewer than ``min_pixels`` pixels, integration weights). What it does not
cover: a put at any other spot than the sampled ones, stacking, and open/close (the cluttered
configs have no open/close). The part it leaves out is the part no rule of imap's world ever shows:
mostly the faces objects rest on (bottoms and, with the turned put, the face that stays down).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

REPORTED_THRESHOLDS = (0.01, 0.02)  # m: besides the mapper's own, so that worlds of both voxel sizes compare
N_SAMPLES = 1000  # the completeness monitor's samples per object (CompletenessMonitor's default)
PUT_SURFACES = 3
PUT_YAWS = 4
HAND_AHEAD, HAND_BELOW = 0.5, 0.3  # imap.sim.actions.Hand.take's hold, m ahead (+ footprint radius) / below the eye


@dataclass(frozen=True)
class CeilingJob:
    """One scene's episodes: the initial world of each, as the other protocols' jobs build it."""

    scene: str
    episodes: int
    seed: int
    config: dict = field(default_factory=dict)

    @property
    def env_seed(self) -> int:
        from imap.eval.runner import Job
        from imap.eval.policies import PolicySpec

        return Job(PolicySpec("ceiling", "random"), self.scene, self.episodes, 1, self.seed).env_seed


def episode_seeds(env_seed: int, n: int) -> list[int]:
    """The episode seeds a :class:`~imap.envs.KitchenEnv` of ``n`` envs seeded ``env_seed`` gives its
    worlds at its first reset (one draw per env, in env order)."""
    import torch

    g = torch.Generator().manual_seed(int(env_seed))
    return [int(torch.randint(0, 2**31 - 1, (1,), generator=g).item()) for _ in range(n)]


def _world(job: CeilingJob):
    from imap.envs.kitchen_env import world_config
    from imap.factory import world_options
    from imap.sim.world import KitchenWorld

    opts = {**world_options(job.config.get("env", {})), "scenes": job.scene, "interaction": True}
    return KitchenWorld(world_config(opts))


def _mapper_range(config: dict) -> tuple[float, float, float]:
    from imap.factory import mapping_options
    from imap.mapping.config import MappingConfig

    m = MappingConfig(**mapping_options(config.get("mapping", {}))["mapper"])
    return m.depth_min_m, m.depth_max_m, m.object_voxel_size


def object_ceilings(world, depth_min: float, depth_max: float, threshold: float) -> list[dict]:
    """The ceilings of every movable object of ``world``'s current (just reset) episode."""
    from imap.mapping.metrics import completeness, sample_mesh_points
    from imap.sim import visibility as vis
    from imap.sim.clutter import is_upright
    from imap.sim.spec import rot_z, translation

    k = world.kitchen
    poses = vis.PoseSet.of_world(world, depth_min, depth_max)
    full = vis.kitchen_scene(k)
    movable = {o.id for o in k.objects}
    open_surfaces = sorted((s for s in k.surfaces if not s.on_object and not s.enclosed_by),
                           key=lambda s: -s.area)
    eye = world.cfg.camera.eye_height
    hand_poses = vis.PoseSet(np.array([[0.0, 0.0, eye]]), np.zeros(1), poses.pitches, poses.tan_half_x,
                             poses.tan_half_y, poses.depth_min, poses.depth_max)
    n_yaw = len(poses.yaws)
    rows = []
    for o in k.objects:
        P = sample_mesh_points(o.mesh_vertices, o.mesh_triangles, N_SAMPLES, seed=0)  # object frame
        T = o.T_world_obj
        look = vis.seen_from_any_pose(full, poses, vis.world_points(P, T))
        alone = vis.kitchen_scene(k, exclude=movable - {o.id})
        clear = look | vis.seen_from_any_pose(alone, poses, vis.world_points(P, T), candidates=~look)
        # in the hand: upright, its yaw relative to the agent as at a take from any heading (turned or not)
        hand = np.zeros(len(P), bool)
        m = k.spec.objects[o.index]
        yaw_obj = np.arctan2(T[1, 0], T[0, 0])
        turn = np.pi if world.cfg.put_yaw == "turned" else 0.0
        only = _only(o)
        for j in range(n_yaw):
            T_agent_obj = translation(HAND_AHEAD + m.footprint_radius, 0.0, eye - HAND_BELOW) @ rot_z(
                yaw_obj - poses.yaws[j] + turn)
            hand |= vis.seen_from_any_pose(only(T_agent_obj), hand_poses, vis.world_points(P, T_agent_obj),
                                           candidates=~(clear | hand))
        # put once: upright at the centre of the largest open surfaces that fit it, other objects gone
        put = np.zeros(len(P), bool)
        fits = [s for s in open_surfaces if s.clearance >= m.height + 0.01 and min(s.half_extent) >= m.footprint_radius]
        for s in fits[:PUT_SURFACES]:
            for q in range(PUT_YAWS):
                T_put = s.T_world_surface @ translation(0, 0, 0.0005) @ rot_z(yaw_obj + q * np.pi / 2)
                scene = _moved(k, o, T_put, movable)
                put |= vis.seen_from_any_pose(scene, poses, vis.world_points(P, T_put),
                                              candidates=~(clear | hand | put))
        interaction = clear | hand | put

        def share(mask, t=threshold):  # what the completeness metric can reach: within t of a seen sample
            return completeness(P, P[mask], t) if mask.any() else 0.0

        rows.append({"object": o.name, "category": o.category, "id": int(o.id), "upright": is_upright(T),
                     "looking": float(look.mean()), "cleared": float(clear.mean()),
                     "hand_new": float((hand & ~clear).mean()), "put_new": float((put & ~(clear | hand)).mean()),
                     "interaction": float(interaction.mean()),
                     "looking_at_threshold": share(look), "interaction_at_threshold": share(interaction),
                     **{f"{k}_at_{int(round(t * 100))}cm": share(m, t) for t in REPORTED_THRESHOLDS
                        for k, m in (("looking", look), ("interaction", interaction))}})
    return rows


def _only(info):
    """A scene of just ``info``'s mesh at a pose (its own occluder)."""
    import open3d as o3d

    from imap.sim import visibility as vis

    def scene(T):
        sc = o3d.t.geometry.RaycastingScene()
        sc.add_triangles(o3d.core.Tensor(vis.world_points(info.mesh_vertices, T).astype(np.float32)),
                         o3d.core.Tensor(np.asarray(info.mesh_triangles, np.uint32)))
        return sc
    return scene


def _moved(kitchen, info, T_world_obj, movable):
    """The kitchen's scene without the movable objects, plus ``info`` at ``T_world_obj``."""
    import open3d as o3d

    from imap.sim import visibility as vis

    scene = vis.kitchen_scene(kitchen, exclude=movable)
    scene.add_triangles(o3d.core.Tensor(vis.world_points(info.mesh_vertices, T_world_obj).astype(np.float32)),
                        o3d.core.Tensor(np.asarray(info.mesh_triangles, np.uint32)))
    return scene


def run_ceiling_job(job: CeilingJob, progress=None) -> dict:
    """Every episode of ``job``: its objects' ceilings and the seconds each episode took."""
    depth_min, depth_max, thr = _mapper_range(job.config)
    world = _world(job)
    rows, seconds = [], []
    try:
        for e, seed in enumerate(episode_seeds(job.env_seed, job.episodes)):
            world.reset(seed)
            t0 = time.process_time()
            for r in object_ceilings(world, depth_min, depth_max, thr):
                rows.append({"scene": job.scene, "episode": e, "episode_seed": seed, **r})
            seconds.append(time.process_time() - t0)
            if progress is not None:
                progress(1)
    finally:
        world.close()
    return {"rows": rows, "cpu_s": seconds}


# --------------------------------------------------------------------------- the protocol
def _run_one(job: CeilingJob) -> dict:
    import torch

    torch.set_num_threads(1)
    return run_ceiling_job(job)


def run_ceiling_jobs(jobs: list[CeilingJob], workers: int | None = None, progress: bool = True) -> list[dict]:
    """Run ``jobs`` (one per scene) in this process or in ``workers`` processes (``None``: one per
    CPU, at most one per job), with a progress bar over episodes."""
    from tqdm.auto import tqdm

    from imap.rl.cpu import available_cpus

    workers = max(1, min(available_cpus(), len(jobs))) if workers is None else workers
    bar = tqdm(total=sum(j.episodes for j in jobs), desc="ceiling", unit="episode", disable=not progress,
               dynamic_ncols=True)
    try:
        if workers <= 1 or len(jobs) <= 1:
            return [run_ceiling_job(j, progress=bar.update) for j in jobs]
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_run_one, j): k for k, j in enumerate(jobs)}
            out: list = [None] * len(jobs)
            for f in as_completed(futures):
                out[futures[f]] = f.result()
                bar.update(jobs[futures[f]].episodes)
            return out
    finally:
        bar.close()


def ceiling_protocol(s) -> dict:
    """``imap-eval ceiling``: the ceilings of every object of ``s.scenes x s.episodes`` initial worlds
    (:class:`~imap.eval.protocols.EvalSettings`; no policies). Writes ``ceiling_objects.csv`` (one
    row per scene, episode and object), ``ceiling.png`` (per scene and per category) and returns the
    summary: ``looking_ceiling`` and ``interaction_ceiling`` (mean over objects, at the completeness
    threshold), overall and per scene, the raw ray shares, the kitchen-clustered interval of the
    gap, the components of the interaction ceiling and the CPU seconds per episode."""
    from imap.eval.plots import plot_bars
    from imap.eval.tables import write_csv as _write_csv
    from imap.eval.stats import kitchen_clustered_difference

    jobs = [CeilingJob(scene, s.episodes, s.seed, s.config) for scene in s.scenes]
    depth_min, depth_max, thr = _mapper_range(s.config)
    results = run_ceiling_jobs(jobs, s.workers, s.progress)
    rows = [r for res in results for r in res["rows"]]
    cpu = np.array([t for res in results for t in res["cpu_s"]])
    cols = ["scene", "episode", "episode_seed", "object", "category", "upright", "looking", "cleared", "hand_new",
            "put_new", "interaction", "looking_at_threshold", "interaction_at_threshold",
            "looking_at_1cm", "interaction_at_1cm", "looking_at_2cm", "interaction_at_2cm"]
    _write_csv(s.out_dir / "ceiling_objects.csv", cols, ([r[c] for c in cols] for r in rows))

    def mean(key, subset):  # None (JSON null) for no objects
        return float(np.mean([r[key] for r in subset])) if subset else None

    per_scene = {}
    for sc in s.scenes:
        sub = [r for r in rows if r["scene"] == sc]
        per_scene[sc] = {"looking_ceiling": mean("looking_at_threshold", sub),
                         "interaction_ceiling": mean("interaction_at_threshold", sub),
                         "raw_looking": mean("looking", sub), "raw_interaction": mean("interaction", sub),
                         "objects_per_episode": len(sub) / max(s.episodes, 1),
                         **{f"{k}_at_{c}": mean(f"{k}_at_{c}", sub) for c in ("1cm", "2cm")
                            for k in ("looking", "interaction")}}
    by_cat = {}
    for r in rows:
        by_cat.setdefault(r["category"], []).append(r)
    episode_means = {key: {(sc, e): float(np.mean([r[key] for r in rows if r["scene"] == sc and r["episode"] == e]))
                           for sc in s.scenes for e in range(s.episodes)}
                     for key in ("looking_at_threshold", "interaction_at_threshold", "looking", "interaction")}
    world = {k: s.config.get("env", {}).get(k) for k in ("placement", "lying_fraction", "put_yaw")}
    summary = {
        "protocol": "ceiling", "seed": s.seed, "scenes": s.scenes, "episodes_per_scene": s.episodes,
        "world": {k: v for k, v in world.items() if v is not None} or "defaults (spread)",
        "threshold_m": thr, "depth_range_m": [depth_min, depth_max], "objects": len(rows),
        "looking_ceiling": mean("looking_at_threshold", rows),
        "interaction_ceiling": mean("interaction_at_threshold", rows),
        "at_thresholds": {f"{int(round(t * 100))}cm": {
            k: mean(f"{k}_at_{int(round(t * 100))}cm", rows) for k in ("looking", "interaction")}
            for t in REPORTED_THRESHOLDS},
        "raw": {"looking": mean("looking", rows), "interaction": mean("interaction", rows),
                "what": "share of surface samples a ray reaches, without the completeness threshold's dilation"},
        "gap": kitchen_clustered_difference(episode_means["interaction_at_threshold"],
                                            episode_means["looking_at_threshold"]),
        "components": {k: mean(k, rows) for k in ("looking", "cleared", "hand_new", "put_new")},
        "lying_objects": {"share": float(np.mean([not r["upright"] for r in rows])) if rows else 0.0,
                          "looking_ceiling": mean("looking_at_threshold", [r for r in rows if not r["upright"]]),
                          "interaction_ceiling": mean("interaction_at_threshold",
                                                      [r for r in rows if not r["upright"]])},
        "per_scene": per_scene,
        "by_category": {c: {"looking_ceiling": mean("looking_at_threshold", v),
                            "interaction_ceiling": mean("interaction_at_threshold", v), "objects": len(v)}
                        for c, v in sorted(by_cat.items())},
        "cpu_s_per_episode": {"mean": float(cpu.mean()) if cpu.size else 0.0,
                              "max": float(cpu.max()) if cpu.size else 0.0,
                              "what": "one core: every object of one kitchen's episode, every reachable pose"},
        "policies": {},
    }
    plot_bars({"looking": {sc: v["looking_ceiling"] for sc, v in per_scene.items()},
               "interaction": {sc: v["interaction_ceiling"] for sc, v in per_scene.items()}},
              s.out_dir / "ceiling.png", ylabel=f"ceiling (mean over objects, {thr * 100:.0f} cm threshold)")
    plot_bars({"looking": {c: v["looking_ceiling"] for c, v in summary["by_category"].items()},
               "interaction": {c: v["interaction_ceiling"] for c, v in summary["by_category"].items()}},
              s.out_dir / "ceiling_by_category.png", ylabel="ceiling (mean over objects)")
    return summary
