"""One kitchen episode at a time: the agent's actions, its observations, and the bookkeeping
behind the rewards and metrics. Pure numpy on the outside; :mod:`imap.envs` wraps several of these
into a batched TorchRL environment.

Interaction follows the original code: the target of ``take``/``put``/``open``/``close`` is the
object under the centre cell of a 5x5 grid over the image — it covers more than a threshold of
that cell or has more than the threshold of its own pixels inside it; the nearest to the centre
wins — within ``reach`` metres.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import sapien

from imap.sim.agent import AgentCamera, AgentState, CameraConfig
from imap.sim.kitchen import Kitchen
from imap.sim.scenes import get_scene, resolve_scenes
from imap.sim.spec import rot_z, translation

NAV_ACTIONS = ("move_ahead", "rotate_left", "rotate_right", "look_up", "look_down")
INTERACT_ACTIONS = ("take", "put")
OPEN_CLOSE_ACTIONS = ("open", "close")


# What the options above the line meant before they existed: checkpoints trained before them (the
# shipped policies of 2026-12-13 and earlier) have no such keys in their config and act in this world.
LEGACY_OPTIONS = {"enclosed_fraction": None, "affordance_in_reach": True, "reward_puts": False}


@dataclass
class WorldConfig:
    """How the kitchens and the agent behave.

    Attributes:
        scenes: a scene name, a split (``"train"``, ``"eval"``) or a list of them; each episode
            draws one of them.
        camera: the agent's camera.
        interaction: enable ``take`` and ``put``.
        open_close: enable ``open`` and ``close`` of doors and drawers (beyond the paper).
        max_steps: episode length (time limit → ``truncated``).
        move_step: distance of ``move_ahead`` (m).
        rotate_deg: angle of ``rotate_left``/``rotate_right``.
        look_deg: angle of ``look_up``/``look_down``.
        pitch_min_deg / pitch_max_deg: camera pitch range (positive looks down).
        start_pitch_deg: pitch at the start of an episode.
        reach: interaction distance from the camera (m): ``take``/``put``/``open``/``close`` act
            only on a target with a centre-cell pixel this close. The original's AI2-THOR
            ``visibilityDistance`` is 1.0 m (cmakcay/interaction-mapping ``envs/thor.py`` l. 48).
        enclosed_fraction: share of the objects placed inside closed cabinets, drawers and the
            fridge at reset; ``None`` uses the scene's own share (0.25 in procedural kitchens). The
            paper's setting is 0: the original spawns with ``InitialRandomSpawn(forceVisible=True)``
            (``envs/thor.py`` l. 398-401), never inside a closed receptacle.
        affordance_in_reach: limit the affordance channels to pixels within ``reach``. The
            original's ``get_observation`` (``envs/thor.py`` l. 211-240) marks every pickupable
            object and every open-or-not-openable receptacle in view, whatever its distance (only
            the action *target* must be in reach): ``False``, the paper's setting.
        reward_puts: ``new_interaction`` also counts the first successful ``put`` onto each
            receptacle surface, as the original's ``interaction_count`` reward, keyed by
            ``(action, objectId)`` for take *and* put (``envs/thor.py`` l. 135-143). Object
            coverage (``interacted_objects``) still counts takes (and opens) only, as the
            original's evaluation (``envs/thor_evaluate.py`` l. 129-133).
        agent_radius: the agent's disc for collision with furniture (m).
        take_threshold / put_threshold / open_threshold: target thresholds (fractions).
        settle_steps: physics steps after ``put``/``open``/``close`` so objects come to rest.
        scene_cache: built kitchens kept per world (the rest are rebuilt on demand).
        max_ids: size of the per-id arrays in observations (object ids are below this).
    """

    scenes: str | list[str] = "train"
    camera: CameraConfig = field(default_factory=CameraConfig)
    interaction: bool = True
    open_close: bool = False
    max_steps: int = 400
    move_step: float = 0.25
    rotate_deg: float = 30.0
    look_deg: float = 15.0
    pitch_min_deg: float = -30.0
    pitch_max_deg: float = 60.0
    start_pitch_deg: float = 0.0
    reach: float = 1.5
    enclosed_fraction: float | None = 0.0
    affordance_in_reach: bool = False
    reward_puts: bool = True
    agent_radius: float = 0.2
    take_threshold: float = 0.3
    put_threshold: float = 0.1
    open_threshold: float = 0.1
    settle_steps: int = 60
    scene_cache: int = 4
    max_ids: int = 192

    @property
    def actions(self) -> tuple[str, ...]:
        return NAV_ACTIONS + (INTERACT_ACTIONS if self.interaction else ()) + (
            OPEN_CLOSE_ACTIONS if self.open_close else ())

    @property
    def affordances(self) -> tuple[str, ...]:
        """One affordance channel per interaction action, in action order."""
        return tuple(a for a in self.actions if a not in NAV_ACTIONS)

    def validate(self) -> None:
        self.camera.validate()
        resolve_scenes(self.scenes)
        checks = [
            (self.max_steps >= 1, f"max_steps must be >= 1, got {self.max_steps}"),
            (0 < self.move_step <= 1.0, f"move_step must be in (0, 1] m, got {self.move_step}"),
            (0 < self.rotate_deg <= 180, f"rotate_deg must be in (0, 180], got {self.rotate_deg}"),
            (0 < self.look_deg <= 90, f"look_deg must be in (0, 90], got {self.look_deg}"),
            (-90 <= self.pitch_min_deg <= self.start_pitch_deg <= self.pitch_max_deg <= 90,
             "need -90 <= pitch_min_deg <= start_pitch_deg <= pitch_max_deg <= 90, got "
             f"{self.pitch_min_deg}, {self.start_pitch_deg}, {self.pitch_max_deg}"),
            (abs(self.start_pitch_deg / self.look_deg - round(self.start_pitch_deg / self.look_deg)) < 1e-6,
             f"start_pitch_deg ({self.start_pitch_deg}) must be a multiple of look_deg ({self.look_deg})"),
            (0 < self.reach <= 10, f"reach must be in (0, 10] m, got {self.reach}"),
            (self.enclosed_fraction is None or 0.0 <= self.enclosed_fraction <= 1.0,
             f"enclosed_fraction must be null (the scene's own) or in [0, 1], got {self.enclosed_fraction}"),
            (0 < self.agent_radius < 1, f"agent_radius must be in (0, 1) m, got {self.agent_radius}"),
            (all(0 < t < 1 for t in (self.take_threshold, self.put_threshold, self.open_threshold)),
             "take/put/open thresholds must be fractions in (0, 1)"),
            (self.settle_steps >= 0, f"settle_steps must be >= 0, got {self.settle_steps}"),
            (self.scene_cache >= 1, f"scene_cache must be >= 1, got {self.scene_cache}"),
            (self.max_ids >= 16, f"max_ids must be >= 16, got {self.max_ids}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)


class _Built:
    """A built kitchen with its agent camera."""

    def __init__(self, name: str, cfg: WorldConfig):
        self.kitchen = Kitchen(get_scene(name))
        if self.kitchen.num_ids > cfg.max_ids:
            raise ValueError(f"scene {name} has {self.kitchen.num_ids} ids > max_ids={cfg.max_ids}; raise max_ids")
        self.camera = AgentCamera(self.kitchen.scene, cfg.camera)


class KitchenWorld:
    """One agent in one kitchen at a time (episodes may switch between the configured scenes).

    Examples:
        >>> w = KitchenWorld(WorldConfig(scenes="tiny_kitchen"))  # doctest: +SKIP
        >>> obs = w.reset(np.random.default_rng(0))               # doctest: +SKIP
        >>> obs = w.step(w.cfg.actions.index("move_ahead"))       # doctest: +SKIP
    """

    def __init__(self, cfg: WorldConfig):
        cfg.validate()
        self.cfg = cfg
        self.scene_names = resolve_scenes(cfg.scenes)
        self.actions = cfg.actions
        self.n_actions = len(self.actions)
        self._cache: OrderedDict[str, _Built] = OrderedDict()
        self.built: _Built | None = None
        H, W = cfg.camera.height, cfg.camera.width
        self._box = (slice(2 * H // 5, 3 * H // 5), slice(2 * W // 5, 3 * W // 5))
        self._box_area = (H // 5) * (W // 5)
        rr, cc = np.mgrid[self._box[0], self._box[1]]
        self._box_rows = rr.astype(np.float64).ravel()
        self._box_cols = cc.astype(np.float64).ravel()
        self._box_center = ((H - 1) / 2.0, (W - 1) / 2.0)
        self._yaw_step = np.deg2rad(cfg.rotate_deg)
        self._pitch_step = np.deg2rad(cfg.look_deg)
        self._pitch_lo = int(round(cfg.pitch_min_deg / cfg.look_deg))
        self._pitch_hi = int(round(cfg.pitch_max_deg / cfg.look_deg))
        self.episode_seed: int | None = None

    # ------------------------------------------------------------------ scenes
    def _get(self, name: str) -> _Built:
        if name in self._cache:
            self._cache.move_to_end(name)
            return self._cache[name]
        built = _Built(name, self.cfg)
        self._cache[name] = built
        while len(self._cache) > self.cfg.scene_cache:
            _, old = self._cache.popitem(last=False)
            old.kitchen.close()
        return built

    @property
    def kitchen(self) -> Kitchen:
        return self.built.kitchen

    @property
    def targets(self) -> dict:
        """What ``take``/``open``/``close`` would act on now (object ids, 0 = nothing) and where ``put``
        would place the held object (``(surface index, T_world_obj)`` or ``None``)."""
        return dict(self._targets)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int) -> dict:
        """Start an episode from ``seed``: same seed → same scene, placement, start and images."""
        self.episode_seed = int(seed)
        rng = np.random.default_rng(self.episode_seed)
        name = self.scene_names[int(rng.integers(len(self.scene_names)))]
        self.built = self._get(name)
        k = self.kitchen
        k.initialize(rng, self.cfg.enclosed_fraction)
        cells = k.grid.reachable_cells
        i, j = cells[int(rng.integers(len(cells)))]
        x, y = k.grid.cell_center(int(i), int(j))
        n_yaw = int(round(360.0 / self.cfg.rotate_deg))
        self.agent = AgentState(x, y, int(rng.integers(n_yaw)), int(round(self.cfg.start_pitch_deg / self.cfg.look_deg)))
        self.held: int = 0  # object id, 0 = nothing
        self._held_group: list[tuple[int, np.ndarray]] = []  # (object index, T_held_obj)
        self._T_agent_held = np.eye(4)
        self.visited = np.zeros(k.grid.num_reachable, dtype=bool)
        self.visited[k.grid.cell_index[k.grid.cell_of(x, y)]] = True
        self.interacted = np.zeros(k.num_ids, dtype=bool)
        self.put_onto = np.zeros(len(k.surfaces), dtype=bool)  # surfaces already put onto (reward_puts)
        self.steps = 0
        self._surface_open = k.surface_open()
        self._open_parts = k.open_parts()
        self.interactable = k.interactable_count + (len(k.parts) if self.cfg.open_close else 0)
        return self._observe(success=True, new_interaction=0.0, new_cell=0.0)

    def step(self, action: int) -> dict:
        """Apply one action (an index into ``self.actions``) and observe. Failed actions are normal steps."""
        if not 0 <= int(action) < self.n_actions:
            raise ValueError(f"action must be an integer in [0, {self.n_actions - 1}] "
                             f"({', '.join(f'{i}={a}' for i, a in enumerate(self.actions))}), got {action}")
        name = self.actions[int(action)]
        a = self.agent
        new_interaction = 0.0
        if name == "move_ahead":
            yaw = a.yaw_steps * self._yaw_step
            nx, ny = a.x + self.cfg.move_step * np.cos(yaw), a.y + self.cfg.move_step * np.sin(yaw)
            success = self.kitchen.grid.is_free(nx, ny)
            if success:
                a.x, a.y = nx, ny
        elif name == "rotate_left":
            a.yaw_steps, success = a.yaw_steps + 1, True
        elif name == "rotate_right":
            a.yaw_steps, success = a.yaw_steps - 1, True
        elif name == "look_up":
            success = a.pitch_steps > self._pitch_lo
            a.pitch_steps -= int(success)
        elif name == "look_down":
            success = a.pitch_steps < self._pitch_hi
            a.pitch_steps += int(success)
        elif name == "take":
            success, new_interaction = self._take()
        elif name == "put":
            success, new_interaction = self._put()
        else:  # open / close
            success, new_interaction = self._open_close(name == "open")
        self.steps += 1
        idx = self.kitchen.grid.cell_index[self.kitchen.grid.cell_of(a.x, a.y)]
        new_cell = 0.0 if self.visited[idx] else 1.0
        self.visited[idx] = True
        return self._observe(success, new_interaction, new_cell)

    # ------------------------------------------------------------------ interactions
    def _take(self) -> tuple[bool, float]:
        oid = self._targets["take"]
        if self.held or oid <= 0:
            return False, 0.0
        k = self.kitchen
        oi = int(k.object_index[oid])
        group = self._group_of(oi)
        T_world_held = k.objects[oi].T_world_obj
        self._held_group = [(g, np.linalg.inv(T_world_held) @ k.objects[g].T_world_obj) for g in group]
        for g in group:
            body = k.objects[g].entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            body.set_kinematic(True)
        k.support[oi] = -1
        # keep the object's yaw relative to the agent; hold it in front of and below the camera
        yaw_obj = np.arctan2(T_world_held[1, 0], T_world_held[0, 0])
        rel = yaw_obj - self.agent.yaw_steps * self._yaw_step
        m = k.spec.objects[oi]
        self._T_agent_held = translation(0.5 + m.footprint_radius, 0.0, self.cfg.camera.eye_height - 0.3) @ rot_z(rel)
        self.held = oid
        k.moving_ids = [k.objects[g].id for g in group]
        first = not self.interacted[oid]
        self.interacted[oid] = True
        self._update_held_pose()
        return True, float(first)

    def _group_of(self, oi: int) -> list[int]:
        """The object and everything resting in/on it (recursively)."""
        k = self.kitchen
        group, frontier = [oi], [oi]
        while frontier:
            cur = frontier.pop()
            for s in k.surfaces:
                if s.on_object and s.owner == k.objects[cur].id:
                    for child in np.flatnonzero(k.support == s.index):
                        if int(child) not in group:
                            group.append(int(child))
                            frontier.append(int(child))
        return group

    def _update_held_pose(self) -> None:
        if not self.held:
            return
        a = self.agent
        T_world_agent = translation(a.x, a.y, 0.0) @ rot_z(a.yaw_steps * self._yaw_step)
        T_world_held = T_world_agent @ self._T_agent_held
        for g, T_held_obj in self._held_group:
            self.kitchen.objects[g].entity.set_pose(sapien.Pose(T_world_held @ T_held_obj))

    def _put(self) -> tuple[bool, float]:
        plan = self._targets["put"]
        if not self.held or plan is None:
            return False, 0.0
        si, T_world_obj = plan
        k = self.kitchen
        oi = int(k.object_index[self.held])
        T_new_held = T_world_obj
        for g, T_held_obj in self._held_group:
            ent = k.objects[g].entity
            ent.set_pose(sapien.Pose(T_new_held @ T_held_obj))
            body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            body.set_kinematic(False)
            body.set_linear_velocity([0.0, 0.0, 0.0])
            body.set_angular_velocity([0.0, 0.0, 0.0])
        k.support[oi] = si
        self.held, self._held_group = 0, []
        k.moving_ids = []
        k.settle(self.cfg.settle_steps)
        first = self.cfg.reward_puts and not self.put_onto[si]
        self.put_onto[si] = True
        return True, float(first)

    def _open_close(self, opening: bool) -> tuple[bool, float]:
        oid = self._targets["open" if opening else "close"]
        if oid <= 0:
            return False, 0.0
        k = self.kitchen
        part = int(k.part_of_object[oid])
        p = k.parts[part]
        k.set_part(part, p.open_q if opening else p.closed_q)
        k.settle(min(10, self.cfg.settle_steps))
        self._open_parts = k.open_parts()
        self._surface_open = k.surface_open(self._open_parts)
        first = opening and not self.interacted[oid]
        self.interacted[oid] |= opening
        return True, float(first)

    # ------------------------------------------------------------------ observation
    def _pick(self, ids: np.ndarray, allowed: np.ndarray, reach_ids: np.ndarray, threshold: float) -> int:
        """The id under the centre cell (see module docstring), or 0."""
        n = len(allowed)
        box = ids[self._box].ravel()
        box_counts = np.bincount(box, minlength=n)
        cand = np.flatnonzero((box_counts > 0) & allowed)
        cand = cand[cand > 0]
        if len(cand) == 0:
            return 0
        total = np.bincount(ids.ravel(), minlength=n)
        frac_box = box_counts[cand] / self._box_area
        frac_own = box_counts[cand] / np.maximum(total[cand], 1)
        in_reach = np.bincount(reach_ids[self._box].ravel(), minlength=n)[cand] > 0
        ok = ((frac_box > threshold) | (frac_own > threshold)) & in_reach
        cand = cand[ok]
        if len(cand) == 0:
            return 0
        if len(cand) == 1:
            return int(cand[0])
        r = np.bincount(box, weights=self._box_rows, minlength=n)[cand] / box_counts[cand]
        c = np.bincount(box, weights=self._box_cols, minlength=n)[cand] / box_counts[cand]
        return int(cand[np.argmin((r - self._box_center[0]) ** 2 + (c - self._box_center[1]) ** 2)])

    def _plan_put(self, surf_img: np.ndarray, reach_img: np.ndarray, depth: np.ndarray, T_world_cam) -> tuple | None:
        """Where the held object would go: (surface index, T_world_obj) or None."""
        k = self.kitchen
        n = len(k.surfaces) + 1
        allowed = np.zeros(n, dtype=bool)
        allowed[1:] = self._surface_open
        held = k.info(self.held)
        oi = int(k.object_index[self.held])
        model = k.spec.objects[oi]
        group_ids = {k.objects[g].id for g, _ in self._held_group}
        for s in k.surfaces:
            if s.owner in group_ids:
                allowed[s.index + 1] = False
        sid = self._pick(surf_img, allowed, np.where(reach_img, surf_img, 0), self.cfg.put_threshold) - 1
        if sid < 0:
            return None
        s = k.surfaces[sid]
        yaw = np.arctan2(held.T_world_obj[1, 0], held.T_world_obj[0, 0])
        if s.on_object:
            recept = k.info(s.owner)
            rm = k.spec.objects[recept.index]
            if model.footprint_radius > 0.85 * rm.footprint_radius or np.any(k.support == s.index):
                return None
            # drop it 1 cm above the inner floor / plate top; it settles physically
            p = s.T_world_surface @ np.array([0.0, 0.0, 0.01, 1.0])
            return sid, translation(*p[:3]) @ rot_z(yaw)
        if model.height > s.clearance or min(s.half_extent) < model.footprint_radius:
            return None
        # candidate spots: the surface's pixels in the centre cell, nearest to the centre first
        box_s = surf_img[self._box].ravel() == sid + 1
        rows, cols = self._box_rows[box_s], self._box_cols[box_s]
        order = np.argsort((rows - self._box_center[0]) ** 2 + (cols - self._box_center[1]) ** 2)
        order = order[:: max(1, len(order) // 12)][:12]
        K = self.built.camera.K
        z = depth[rows[order].astype(int), cols[order].astype(int)]
        P_cam = np.stack([(cols[order] + 0.5 - K[0, 2]) / K[0, 0] * z, (rows[order] + 0.5 - K[1, 2]) / K[1, 1] * z, z,
                          np.ones_like(z)])
        T_surface_world = np.linalg.inv(s.T_world_surface)
        P_s = T_surface_world @ T_world_cam @ P_cam
        r = model.footprint_radius
        others = [o for o in np.flatnonzero(k.support == s.index)]
        other_xy = [(T_surface_world @ k.objects[o].T_world_obj)[:2, 3] for o in others]
        other_r = [k.spec.objects[o].footprint_radius for o in others]
        for u, v in P_s[:2].T:
            u = float(np.clip(u, -s.half_extent[0] + r, s.half_extent[0] - r))
            v = float(np.clip(v, -s.half_extent[1] + r, s.half_extent[1] - r))
            if all(np.hypot(u - xy[0], v - xy[1]) >= r + ro + 0.01 for xy, ro in zip(other_xy, other_r)):
                p = s.T_world_surface @ np.array([u, v, 0.003, 1.0])
                return sid, translation(*p[:3]) @ rot_z(yaw)
        return None

    def _observe(self, success: bool, new_interaction: float, new_cell: float) -> dict:
        self._update_held_pose()
        b, k, a, cfg = self.built, self.kitchen, self.agent, self.cfg
        T_world_cam = b.camera.set_pose(a.x, a.y, a.yaw_steps * self._yaw_step, a.pitch_steps * self._pitch_step)
        k.scene.update_render()
        cam = b.camera.camera
        cam.take_picture()
        color = cam.get_picture("Color")
        position = cam.get_picture("Position")
        seg = cam.get_picture("Segmentation")
        shape_ids = seg[..., 0]
        instance = k.shape_to_object[shape_ids]
        depth = np.maximum(-position[..., 2], 0.0)
        in_reach = depth * b.camera.ray_scale <= cfg.reach
        reach_ids = np.where(in_reach, instance, 0)
        not_held = instance != self.held if self.held else np.ones_like(in_reach)
        shown = in_reach if cfg.affordance_in_reach else True  # pixels the affordance channels may mark
        H, W = cfg.camera.height, cfg.camera.width
        aff = np.zeros((len(cfg.affordances), H, W), dtype=np.uint8)
        targets = {"take": 0, "put": None, "open": 0, "close": 0}
        if cfg.interaction:
            aff[0] = k.pickupable[instance] & shown & not_held
            surf = k.shape_to_surface[shape_ids]
            surf_open = np.concatenate([[False], self._surface_open])[surf + 1]
            aff[1] = surf_open & shown & not_held
            if not self.held:
                allowed = k.pickupable.copy()
                targets["take"] = self._pick(instance, allowed, reach_ids, cfg.take_threshold)
            else:
                targets["put"] = self._plan_put(surf + 1, in_reach & not_held, depth, T_world_cam)
        if cfg.open_close:
            c = 2 if cfg.interaction else 0
            op = self._open_parts[instance]
            openable = k.openable[instance] & shown
            aff[c] = openable & ~op
            aff[c + 1] = openable & op
            targets["open"] = self._pick(instance, k.openable & ~self._open_parts, reach_ids, cfg.open_threshold)
            targets["close"] = self._pick(instance, k.openable & self._open_parts, reach_ids, cfg.open_threshold)
        self._targets = targets
        yaw = a.yaw_steps * self._yaw_step
        mask = np.ones(self.n_actions, dtype=bool)
        mask[0] = k.grid.is_free(a.x + cfg.move_step * np.cos(yaw), a.y + cfg.move_step * np.sin(yaw))
        mask[3] = a.pitch_steps > self._pitch_lo
        mask[4] = a.pitch_steps < self._pitch_hi
        if cfg.interaction:
            mask[5] = (not self.held) and targets["take"] > 0
            mask[6] = bool(self.held) and targets["put"] is not None
        if cfg.open_close:
            c = 7 if cfg.interaction else 5
            mask[c] = targets["open"] > 0
            mask[c + 1] = targets["close"] > 0
        poses = np.tile(np.eye(4, dtype=np.float32), (cfg.max_ids, 1, 1))
        poses[: k.num_ids] = k.object_poses()
        return {
            # both shader packs clamp colours to [0, 1]
            "rgb": (color[..., :3] * 255.0 + 0.5).astype(np.uint8).transpose(2, 0, 1),
            "depth": depth[None].astype(np.float32, copy=False),
            "instance": instance[None],
            "affordance": aff,
            "action_mask": mask,
            "K": b.camera.K.astype(np.float32),
            "T_world_cam": T_world_cam.astype(np.float32),
            "T_world_obj": poses,
            "held_object": self.held,
            "action_success": bool(success),
            "new_interaction": float(new_interaction),
            "new_cell": float(new_cell),
            "interacted_objects": int(self.interacted.sum()),
            "visited_cells": int(self.visited.sum()),
            "reachable_cells": k.grid.num_reachable,
            "interactable_objects": int(self.interactable),
            "truncated": self.steps >= cfg.max_steps,
        }
