"""One kitchen episode at a time: :class:`WorldConfig` (how the kitchens and the agent behave) and
:class:`KitchenWorld`, which runs the episode and keeps its books (steps, visited cells, what was
interacted with: the reward components and the metrics' counters). Pure numpy on the outside;
:mod:`imap.envs` wraps several of these into a batched TorchRL environment.

The world's jobs live beside it: :mod:`imap.sim.targets` (what ``take``/``put``/``open``/``close``
would act on, the original's centre-cell rule), :mod:`imap.sim.actions` (what they do to the
kitchen), :mod:`imap.sim.observation` (the pictures, affordance channels and action mask, by
action name).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from imap import faults
from imap.schema import WorldOptions
from imap.sim.actions import Hand, open_close
from imap.sim.agent import AgentCamera, AgentState, CameraConfig
from imap.sim.clutter import PLACEMENTS, PlacementError
from imap.sim.kitchen import Kitchen
from imap.sim.observation import action_mask, affordance_channels, observation, render
from imap.sim.scenes import get_scene, resolve_scenes
from imap.sim.targets import CentreCell, plan_put

NAV_ACTIONS = ("move_ahead", "rotate_left", "rotate_right", "look_up", "look_down")
INTERACT_ACTIONS = ("take", "put")
OPEN_CLOSE_ACTIONS = ("open", "close")
PUT_YAWS = ("kept", "turned")
PUT_RECEPTACLES = ("surface", "counter_run", "object")
AFFORDANCE_CHANNELS = ("imap", "original")
MOVEMENTS = ("continuous", "grid")
AFFORDANCES = ("gt", "learned")
AFFORDANCE_RUNTIMES = ("torch", "onnxruntime")  # imap.models.unet.RUNTIMES (the sim does not import the models)
TAKEABLE_SAMPLES = 64  # surface samples per object for the takeability check of a cluttered world


# What the options above the line meant before they existed: checkpoints trained before them (the
# shipped policies of 2026-12-13 and earlier) have no such keys in their config and act in this world.
# (keywords, not a dict literal: the option ``affordance`` shares its name with the TensorDict key)
LEGACY_OPTIONS = dict(enclosed_fraction=None, affordance_in_reach=True, reward_puts=False, affordance_novel=False,
                      placement="spread", lying_fraction=0.0, put_yaw="kept", put_receptacles="surface",
                      affordance_channels="imap", movement="continuous", affordance="gt", affordance_model=None,
                      affordance_runtime="torch",
                      # settable from YAML since 2026-12-22, always with these values before
                      pitch_min_deg=-30.0, pitch_max_deg=60.0, start_pitch_deg=0.0, agent_radius=0.2,
                      take_threshold=0.3, put_threshold=0.1, open_threshold=0.1)

#: WorldConfig fields a config does not set (imap.schema.WorldOptions has every other one): how the process runs
#: the world, not how the world behaves — settling steps of the physics, kitchens kept built, the size
#: of the per-id arrays of the specs. Code may still pass them (tests, benchmarks).
INTERNAL_FIELDS = ("settle_steps", "scene_cache", "max_ids")


@dataclass
class WorldConfig(WorldOptions):
    """How the kitchens and the agent behave: the options of :class:`imap.schema.WorldOptions` (the
    ``env`` section of a config; defaults there), the camera's internal settings and the internal
    fields at the end.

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
        affordance_novel: the ``take`` (and ``open``) affordance channel marks only objects not
            yet taken (parts not yet opened) in the episode. The policy has no memory, and the
            paper's channels look the same before and after an object was taken, so a put object
            is taken again at once (measured: ~3 takes per distinct object). The ``put`` channel is
            unchanged: a held object must go somewhere, and hiding used surfaces would leave it
            nowhere to see. Not in the paper (``False``); ``conf/interact_nav_novel.yaml``. Only
            the channels change: the action mask, the targets and the rewards are the same.
        placement: how objects are placed at reset: ``"spread"`` (uniformly over the open
            surfaces: nothing hides anything) or ``"clutter"`` (packed into clusters against the
            back of a few surfaces, sinks and high shelves favoured, smallest objects at the back:
            :mod:`imap.sim.clutter`). Not in the paper; ``conf/clutter/``.
        lying_fraction: share of the objects that can rest stably otherwise (vessels upside down,
            boxy objects on their side) placed so at reset; ``take`` rights them. 0: all upright.
        put_yaw: ``"kept"`` (the object keeps its yaw relative to the agent from take to put, as
            the original) or ``"turned"``: ``take`` turns it half round in the hand, so the side that
            faced away from the agent (against the wall, behind its neighbours) faces the camera
            while carried and after the put.
        put_receptacles: what one put reward is keyed by (``reward_puts``): ``"surface"`` (each
            receptacle surface: a counter module's top, a shelf board, a drawer, an oven) or
            ``"counter_run"`` (the original's AI2-THOR granularity: the tops of the counter modules
            along one wall are one receptacle, as a ``CounterTop`` spans a counter run; every other
            surface stays its own). The original keys by ``(action, objectId)``
            (``envs/thor.py`` l. 136-143). ``"object"`` (not the original's): the first put of each
            object pays, wherever it goes, so a re-take followed by a put elsewhere pays nothing
            (issue 22's re-take loop).
        affordance_channels: ``"imap"`` (``take``: pickupable pixels except the held object's;
            ``put``: pixels of open receptacle *surfaces*, plates and bowls included, except the
            held object's) or ``"original"`` (``envs/thor.py`` l. 231-236: ``take`` marks every
            pickupable pixel, the held object's included; ``put`` marks, ``elif``, whole
            receptacles that are not pickupable and hold an open surface — plates and bowls only
            in ``take``). Only the channels change: targets, mask and rewards do not.
        movement: ``"continuous"`` (``move_ahead`` goes ``move_step`` along the heading) or
            ``"grid"`` (then snaps to the centre of the reachable 0.25 m cell it ended in, as the
            original teleports to the nearest reachable grid position after every ``MoveAhead``,
            ``envs/thor.py`` l. 355-361).
        affordance: ``"gt"`` (the simulator's channels, the paper's) or ``"learned"``: the take and
            put channels from :class:`~imap.models.affordance.AffordanceUNet` on rgb and depth, put
            in by :func:`imap.factory.build_env` (the ``LearnedAffordance`` transform; the world
            itself always computes the simulator's, which its action mask needs). docs/affordances.md.
        affordance_model: the model file of ``affordance: learned`` (``None``: the shipped
            ``imap/checkpoints/affordance_unet.pt``).
        affordance_runtime: how ``affordance: learned`` runs its network (:data:`imap.models.unet.RUNTIMES`):
            ``"torch"`` or ``"onnxruntime"`` (:class:`~imap.models.unet.OnnxRuntimeUNet`, the ``onnx`` extra).
        agent_radius: the agent's disc for collision with furniture (m).
        take_threshold / put_threshold / open_threshold: target thresholds (fractions).
        settle_steps: physics steps after ``put``/``open``/``close`` so objects come to rest.
        scene_cache: built kitchens kept per world (the rest are rebuilt on demand).
        max_ids: size of the per-id arrays in observations (object ids are below this).
    """

    # the options a config sets are imap.schema.WorldOptions' fields (their defaults are stated there,
    # once); the camera is the full CameraConfig, and the fields below are internal (INTERNAL_FIELDS)
    camera: CameraConfig = field(default_factory=CameraConfig)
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
            (self.placement in PLACEMENTS,
             f"placement must be one of {', '.join(PLACEMENTS)}, got {self.placement!r}"),
            (0.0 <= self.lying_fraction <= 1.0, f"lying_fraction must be in [0, 1], got {self.lying_fraction}"),
            (self.put_yaw in PUT_YAWS, f"put_yaw must be one of {', '.join(PUT_YAWS)}, got {self.put_yaw!r}"),
            (self.put_receptacles in PUT_RECEPTACLES,
             f"put_receptacles must be one of {', '.join(PUT_RECEPTACLES)}, got {self.put_receptacles!r}"),
            (self.affordance_channels in AFFORDANCE_CHANNELS,
             f"affordance_channels must be one of {', '.join(AFFORDANCE_CHANNELS)}, got {self.affordance_channels!r}"),
            (self.movement in MOVEMENTS, f"movement must be one of {', '.join(MOVEMENTS)}, got {self.movement!r}"),
            (self.affordance in AFFORDANCES,
             f"affordance must be one of {', '.join(AFFORDANCES)}, got {self.affordance!r}"),
            (self.affordance_runtime in AFFORDANCE_RUNTIMES,
             f"affordance_runtime must be one of {', '.join(AFFORDANCE_RUNTIMES)}, got {self.affordance_runtime!r}"),
            (self.affordance == "gt" or self.interaction,
             "affordance: learned predicts the take and put channels: it needs interaction: true"),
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
        >>> obs = w.reset(0)                                      # doctest: +SKIP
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
        self.replaced = 0  # objects re-placed at the last reset to keep them takeable (cluttered world)
        self.placement_fallback: str | bool = False  # why the last reset fell back to the spread placement
        self.placement_fallbacks = 0  # resets that did, since this world was made
        self._cell = CentreCell(cfg.camera.height, cfg.camera.width)
        self._yaw_step = np.deg2rad(cfg.rotate_deg)
        self._pitch_step = np.deg2rad(cfg.look_deg)
        self._pitch_lo = int(round(cfg.pitch_min_deg / cfg.look_deg))
        self._pitch_hi = int(round(cfg.pitch_max_deg / cfg.look_deg))
        self.episode_seed: int | None = None
        self.hand = Hand()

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
    def held(self) -> int:
        """Id of the carried object, 0 = nothing."""
        return self.hand.held

    @property
    def cached_scenes(self) -> list[str]:
        """Names of the built kitchens kept (at most ``scene_cache``), least recently used first."""
        return list(self._cache)

    @property
    def targets(self) -> dict:
        """What ``take``/``open``/``close`` would act on now (object ids, 0 = nothing) and where ``put``
        would place the held object (``(surface index, T_world_obj)`` or ``None``)."""
        return dict(self._targets)

    def close(self) -> None:
        """Release every built kitchen (SAPIEN scenes); the world cannot be used afterwards."""
        for b in self._cache.values():
            b.kitchen.close()
        self._cache.clear()
        self.built = None

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int) -> dict:
        """Start an episode from ``seed``: same seed → same scene, placement, start and images."""
        self.episode_seed = int(seed)
        rng = np.random.default_rng(self.episode_seed)
        name = self.scene_names[int(rng.integers(len(self.scene_names)))]
        self.built = self._get(name)
        faults.point("env.reset")  # tests: a signal with the scene built, the episode not
        k = self.kitchen
        self.placement_fallback = False
        if self.cfg.placement == "spread" and self.cfg.lying_fraction <= 0:
            k.initialize(rng, self.cfg.enclosed_fraction)
        else:
            try:
                k.initialize(rng, self.cfg.enclosed_fraction, self.cfg.placement, self.cfg.lying_fraction)
                self._ensure_takeable(rng, name)
            except PlacementError as err:
                # A crowded kitchen where the cluttered placement cannot leave every object takeable
                # (1 of 244 resets over every kitchen, docs/env.md): this episode gets the spread
                # placement instead, from the same generator, and says so (``placement_fallback``,
                # ``placement_fallbacks``) rather than stopping a training of millions of frames.
                k.initialize(rng, self.cfg.enclosed_fraction)
                self.placement_fallback = str(err)
                self.placement_fallbacks += 1
        cells = k.grid.reachable_cells
        i, j = cells[int(rng.integers(len(cells)))]
        x, y = k.grid.cell_center(int(i), int(j))
        n_yaw = int(round(360.0 / self.cfg.rotate_deg))
        self.agent = AgentState(x, y, int(rng.integers(n_yaw)), int(round(self.cfg.start_pitch_deg / self.cfg.look_deg)))
        self.hand = Hand()
        self.visited = np.zeros(k.grid.num_reachable, dtype=bool)
        self.visited[k.grid.cell_index[k.grid.cell_of(x, y)]] = True
        self.interacted = np.zeros(k.num_ids, dtype=bool)
        # what has been put already (reward_puts): receptacles (one per surface, or per counter run),
        # or the objects themselves (put_receptacles "object": keyed by the object's id)
        self._put_key = k.counter_runs() if self.cfg.put_receptacles == "counter_run" else np.arange(len(k.surfaces))
        self.put_onto = np.zeros(k.num_ids if self.cfg.put_receptacles == "object" else len(k.surfaces), dtype=bool)
        self.steps = 0
        self._surface_open = k.surface_open()
        self._open_parts = k.open_parts()
        self.interactable = k.interactable_count + (len(k.parts) if self.cfg.open_close else 0)
        return self._observe(success=True, new_interaction=0.0, new_cell=0.0)

    def _ensure_takeable(self, rng: np.random.Generator, name: str, rounds: int = 6) -> None:
        """Re-place (upright, on an open surface) every object that no reachable pose can take
        (:func:`imap.sim.visibility.takeable`), until all can."""
        from imap.geometry import sample_mesh_points
        from imap.sim import visibility

        k = self.kitchen
        if not hasattr(self.built, "samples"):  # object meshes never change: sample them once per kitchen
            self.built.samples = [sample_mesh_points(o.mesh_vertices, o.mesh_triangles, TAKEABLE_SAMPLES, seed=0)
                                  for o in k.objects]
        poses = visibility.PoseSet.of_world(self)
        self.replaced = 0

        def untakeable(candidates):
            scene = visibility.kitchen_scene(k)
            return [oi for oi in candidates if k.objects[oi].pickupable and not visibility.takeable(
                scene, poses, visibility.world_points(self.built.samples[oi], k.objects[oi].T_world_obj),
                self.cfg.reach)[0]]

        bad = untakeable(range(len(k.objects)))
        for _ in range(rounds):
            if not bad:
                return
            for oi in bad:
                k.replace_object(oi, rng)
            self.replaced += len(bad)
            # a re-placed object can hide another, so everything is checked again
            bad = untakeable(range(len(k.objects)))
        if not bad:
            return
        raise PlacementError(f"{name}: {len(bad)} object(s) ({', '.join(k.objects[oi].name for oi in bad)}) cannot be "
                           f"placed where a reachable pose can take them (episode seed {self.episode_seed}); "
                           "lower env.lying_fraction or use env.placement: spread")

    def observe(self) -> dict:
        """The observation of the current state without acting (e.g. after placing the agent by hand)."""
        return self._observe(success=True, new_interaction=0.0, new_cell=0.0)

    def step(self, action: int) -> dict:
        """Apply one action (an index into ``self.actions``) and observe. Failed actions are normal steps."""
        if not 0 <= int(action) < self.n_actions:
            raise ValueError(f"action must be an integer in [0, {self.n_actions - 1}] "
                             f"({', '.join(f'{i}={a}' for i, a in enumerate(self.actions))}), got {action}")
        name = self.actions[int(action)]
        a, cfg = self.agent, self.cfg
        new_interaction = 0.0
        if name == "move_ahead":
            nx, ny = self._ahead()
            success = self.kitchen.grid.is_free(nx, ny)
            if success and cfg.movement == "grid":  # the original's snap back onto the grid
                nx, ny = self.kitchen.grid.cell_center(*self.kitchen.grid.cell_of(nx, ny))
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
            oid = self._targets["take"]
            success = not self.held and oid > 0
            if success:
                self.hand.take(self.kitchen, oid, a, self._yaw_step, cfg.camera.eye_height, cfg.put_yaw == "turned")
                self._surface_open = self.kitchen.surface_open(self._open_parts)
                new_interaction = float(not self.interacted[oid])  # the first take of this object
                self.interacted[oid] = True
        elif name == "put":
            plan = self._targets["put"]
            success = bool(self.held) and plan is not None
            if success:
                surface, T_world_obj = plan
                key = self.held if cfg.put_receptacles == "object" else self._put_key[surface]
                self.hand.put(self.kitchen, surface, T_world_obj, cfg.settle_steps)
                self._surface_open = self.kitchen.surface_open(self._open_parts)
                new_interaction = float(cfg.reward_puts and not self.put_onto[key])  # first put onto it (of it)
                self.put_onto[key] = True
        else:  # open / close
            opening = name == "open"
            oid = self._targets[name]
            success = oid > 0
            if success:
                open_close(self.kitchen, oid, opening, cfg.settle_steps)
                self._open_parts = self.kitchen.open_parts()
                self._surface_open = self.kitchen.surface_open(self._open_parts)
                new_interaction = float(opening and not self.interacted[oid])  # the first opening of it
                self.interacted[oid] |= opening
        self.steps += 1
        idx = self.kitchen.grid.cell_index[self.kitchen.grid.cell_of(a.x, a.y)]
        new_cell = 0.0 if self.visited[idx] else 1.0
        self.visited[idx] = True
        return self._observe(success, new_interaction, new_cell)

    def _ahead(self) -> tuple[float, float]:
        """Where ``move_ahead`` would put the agent."""
        a = self.agent
        yaw = a.yaw_steps * self._yaw_step
        return a.x + self.cfg.move_step * np.cos(yaw), a.y + self.cfg.move_step * np.sin(yaw)

    # ------------------------------------------------------------------ observation
    def _observe(self, success: bool, new_interaction: float, new_cell: float) -> dict:
        b, k, a, cfg = self.built, self.kitchen, self.agent, self.cfg
        self.hand.follow(k, a, self._yaw_step)
        pic = render(b.camera, k, a.x, a.y, a.yaw_steps * self._yaw_step, a.pitch_steps * self._pitch_step)
        instance, held = pic.instance, self.held
        in_reach = pic.depth_m * b.camera.ray_scale <= cfg.reach
        reach_ids = np.where(in_reach, instance, 0)
        not_held = instance != held if held else np.ones_like(in_reach)
        shown = in_reach if cfg.affordance_in_reach else True  # pixels the affordance channels may mark
        channels: dict[str, np.ndarray] = {}
        targets = {"take": 0, "put": None, "open": 0, "close": 0}
        if cfg.interaction:
            surf = k.shape_to_surface[pic.shape_ids]
            if cfg.affordance_channels == "original":  # envs/thor.py l. 231-236: objects, not surfaces
                channels["take"] = k.pickupable[instance] & shown
                receptacle = np.zeros(k.num_ids, dtype=bool)
                receptacle[k.surface_owner[self._surface_open]] = True
                channels["put"] = (receptacle & ~k.pickupable)[instance] & shown
            else:
                channels["take"] = k.pickupable[instance] & shown & not_held
                channels["put"] = np.concatenate([[False], self._surface_open])[surf + 1] & shown & not_held
            if cfg.affordance_novel:
                channels["take"] &= ~self.interacted[instance]
            if not held:
                targets["take"] = self._cell.pick(instance, k.pickupable.copy(), reach_ids, cfg.take_threshold)
            else:
                targets["put"] = plan_put(self._cell, k, held, self.hand.carried_ids, self._surface_open, surf + 1,
                                          in_reach & not_held, pic.depth_m, b.camera.K, pic.T_world_cam,
                                          cfg.put_threshold)
        if cfg.open_close:
            op = self._open_parts[instance]
            openable = k.openable[instance] & shown
            channels["open"], channels["close"] = openable & ~op, openable & op
            if cfg.affordance_novel:
                channels["open"] &= ~self.interacted[instance]
            targets["open"] = self._cell.pick(instance, k.openable & ~self._open_parts, reach_ids, cfg.open_threshold)
            targets["close"] = self._cell.pick(instance, k.openable & self._open_parts, reach_ids, cfg.open_threshold)
        self._targets = targets
        feasible = {"move_ahead": k.grid.is_free(*self._ahead()), "rotate_left": True, "rotate_right": True,
                    "look_up": a.pitch_steps > self._pitch_lo, "look_down": a.pitch_steps < self._pitch_hi,
                    "take": not held and targets["take"] > 0, "put": bool(held) and targets["put"] is not None,
                    "open": targets["open"] > 0, "close": targets["close"] > 0}
        poses = np.tile(np.eye(4, dtype=np.float32), (cfg.max_ids, 1, 1))
        poses[: k.num_ids] = k.object_poses()
        return observation(
            pic, b.camera.K, affordance_channels(cfg.affordances, channels, instance.shape),
            action_mask(self.actions, feasible), poses, held=held, success=success, new_interaction=new_interaction,
            new_cell=new_cell, interacted=int(self.interacted.sum()), visited=int(self.visited.sum()),
            reachable=k.grid.num_reachable, interactable=self.interactable, truncated=self.steps >= cfg.max_steps)
