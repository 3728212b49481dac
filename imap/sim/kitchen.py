"""A built SAPIEN kitchen: scene construction (once), per-episode initialisation (cheap), and the
ground truth the rest of imap reads (object table, surfaces, poses, meshes, navigation grid).

Building is separate from re-initialising (the ManiSkill pattern): :meth:`Kitchen.initialize`
places objects and sets joint positions without creating or destroying any SAPIEN entity, so
thousands of episodes reuse one scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import sapien

from imap.sim import builder, clutter
from imap.sim.geometry import body_mesh
from imap.sim.layout import KitchenSpec
from imap.sim.objects import surface_point
from imap.sim.render import new_scene
from imap.sim.spec import rot_z, translation

_REST_GAP = 0.0005  # m between an object's base and its surface at reset

ObjectKind = Literal["structure", "fixture", "part", "object"]


@dataclass
class ObjectInfo:
    """Ground truth of one segmentable thing (the room, a fixture, a door/drawer, a movable object).

    Attributes:
        id: the value of this thing in the ``instance`` image (0 is reserved for "nothing").
        name: unique name (``"Apple_2"``, ``"cabinet_3"``, ``"cabinet_3/door0"``).
        category: AI2-THOR style category.
        kind: ``"structure"`` (room shell), ``"fixture"`` (furniture body), ``"part"`` (a door or
            drawer link) or ``"object"`` (movable).
        pickupable / receptacle / openable: interaction flags.
        entity_ids: SAPIEN ``per_scene_id`` of its entities (links), channel 1 of ``Segmentation``.
        shape_ids: ``per_scene_id`` of its render shapes, channel 0 of ``Segmentation``.
        mesh_vertices / mesh_triangles: ground-truth visual mesh in the object's (link's) frame.
        entity: the SAPIEN entity whose pose is the object's pose.
    """

    id: int
    name: str
    category: str
    kind: ObjectKind
    pickupable: bool
    receptacle: bool
    openable: bool
    entity_ids: tuple[int, ...]
    shape_ids: tuple[int, ...]
    mesh_vertices: np.ndarray
    mesh_triangles: np.ndarray
    entity: sapien.Entity = field(repr=False)
    index: int = -1  # index into Kitchen.objects (movable objects) or Kitchen.parts (parts), else -1

    @property
    def T_world_obj(self) -> np.ndarray:
        return self.entity.pose.to_transformation_matrix()


@dataclass
class SurfaceInfo:
    """A receptacle surface in the built kitchen (fixture surfaces and receptacle objects)."""

    index: int
    name: str
    owner: int  # object id of the fixture or object that carries it
    entity: sapien.Entity = field(repr=False)
    T_link_surface: np.ndarray = field(default_factory=lambda: np.eye(4))
    half_extent: tuple[float, float] = (0.0, 0.0)
    clearance: float = 0.0
    enclosed_by: tuple[int, ...] = ()  # part ids (doors/drawers) that reveal it when open
    on_object: bool = False  # the surface of a movable receptacle (bowl, pan, plate, ...)

    @property
    def T_world_surface(self) -> np.ndarray:
        return self.entity.pose.to_transformation_matrix() @ self.T_link_surface

    @property
    def area(self) -> float:
        return 4.0 * self.half_extent[0] * self.half_extent[1]


@dataclass
class PartState:
    """A door or drawer joint: which articulation and joint index, and its closed/open positions."""

    object_id: int
    articulation: object
    joint_index: int
    closed_q: float
    open_q: float


class Kitchen:
    """One kitchen scene in SAPIEN.

    Args:
        spec: the layout to build.
        timestep: physics time step (s).

    Examples:
        >>> from imap.sim.scenes import get_scene
        >>> k = Kitchen(get_scene("tiny_kitchen"))   # doctest: +SKIP
        >>> k.initialize(np.random.default_rng(0))  # doctest: +SKIP
    """

    def __init__(self, spec: KitchenSpec, timestep: float = 1.0 / 100.0):
        self.spec = spec
        self.scene = new_scene(timestep)
        self.infos: list[ObjectInfo] = [None]  # index = object id; 0 = nothing
        self.surfaces: list[SurfaceInfo] = []
        self.parts: list[PartState] = []
        self.objects: list[ObjectInfo] = []  # movable objects, in spec order
        self._fixture_surfaces: dict[tuple[str, str], int] = {}
        self._articulations = []
        self._shape_surface: dict[int, int] = {}  # render-shape id -> surface index
        self._build_lights()
        for f in spec.fixtures:
            self._build_fixture(f)
        for k, m in enumerate(spec.objects):
            self._build_object(k, m, spec.object_names[k])
        self._build_lookups()
        self.grid = spec.nav_grid()
        self.interactable_count = sum(1 for o in self.objects if o.pickupable)
        self.support = np.full(len(self.objects), -1, dtype=np.int64)  # surface index under each object
        # every shape (visual and collider) of each movable object, for its resting frames when lying
        self._hull_vertices = [body_mesh(m.shapes, visual_only=False)[0] for m in spec.objects]
        self._placed: dict[int, list[tuple[float, float, float]]] = {}  # surface -> (x, y, r) of this episode
        self._poses: np.ndarray | None = None
        self._poses_stale = True
        self.moving_ids: list[int] = []  # ids whose pose changes without physics (the carried group)

    # ------------------------------------------------------------------ building
    def _build_lights(self) -> None:
        a = self.spec.light
        self.scene.set_ambient_light([a, a, a])
        self.scene.add_directional_light([0.3, 0.4, -1.0], [0.9, 0.88, 0.82], shadow=False)
        sx, sy = self.spec.size
        self.scene.add_point_light([sx / 2, sy / 2, self.spec.wall_height - 0.2], [1.2, 1.2, 1.1], shadow=False)

    def _new_id(self) -> int:
        self.infos.append(None)
        return len(self.infos) - 1

    def _build_fixture(self, f) -> None:
        kind: ObjectKind = "structure" if f.structure else "fixture"
        if len(f.links) == 1:
            ent = builder.build_body(self.scene, f.links[0].shapes, f.name, "static", f.T_world_fixture)
            entities = [ent]
        else:
            ab = builder.MeshArticulationBuilder()
            ab.set_scene(self.scene)
            lbs = []
            for link in f.links:
                lb = ab.create_link_builder(lbs[link.parent] if link.parent is not None else None)
                lb.set_name(f"{f.name}/{link.name}")
                builder.add_shapes(lb, link.shapes)
                if link.parent is not None:
                    lb.set_joint_name(f"{f.name}/{link.name}")
                    lb.set_joint_properties(link.joint, limits=[list(link.limits)],
                                            pose_in_parent=sapien.Pose(link.T_parent_joint),
                                            pose_in_child=sapien.Pose(link.T_child_joint), friction=0.0,
                                            damping=10.0)
                lbs.append(lb)
            ab.set_initial_pose(sapien.Pose(f.T_world_fixture))
            art = ab.build(fix_root_link=True)
            art.name = f.name
            self._articulations.append(art)
            link_by_name = {lk.entity.name: lk.entity for lk in art.links}
            entities = [link_by_name[f"{f.name}/{link.name}"] for link in f.links]
            joints = {j.name: (k, j) for k, j in enumerate(art.active_joints)}
        ids = []
        for li, (link, ent) in enumerate(zip(f.links, entities)):
            oid = self._new_id()
            ids.append(oid)
            name = f.name if li == 0 else f"{f.name}/{link.name}"
            V, F = body_mesh(link.shapes)
            self.infos[oid] = ObjectInfo(oid, name, f.category if li == 0 else link.category,
                                         kind if li == 0 else "part", False, bool(f.surfaces) and li == 0,
                                         link.openable, (int(ent.per_scene_id),),
                                         tuple(builder.visual_shape_ids(ent)), V, F, ent)
            if link.openable:
                k, joint = joints[f"{f.name}/{link.name}"]
                joint.set_drive_property(2000.0, 200.0)
                joint.set_drive_target(link.closed_q)
                self.infos[oid].index = len(self.parts)
                self.parts.append(PartState(oid, art, k, link.closed_q, link.open_q))
        # receptacle surfaces: the visual shape with a matching ``surface`` name renders each one
        for s in f.surfaces:
            idx = len(self.surfaces)
            self.surfaces.append(SurfaceInfo(idx, f"{f.name}/{s.name}", ids[s.link], entities[s.link], s.T_link_surface,
                                             s.half_extent, s.clearance, tuple(ids[i] for i in s.enclosed_by)))
            self._fixture_surfaces[(f.name, s.name)] = idx
        self._surface_shapes_of(f.links, entities, f.name)

    def _surface_shapes_of(self, links, entities, fname) -> None:
        """Remember which render shape ids show which surface (for the ``put`` affordance)."""
        for link, ent in zip(links, entities):
            ids = builder.visual_shape_ids(ent)
            visuals = builder.visual_groups(link.shapes)
            assert len(ids) == len(visuals), (fname, len(ids), len(visuals))
            for sid, s in zip(ids, visuals):
                if s.surface is not None:
                    key = (fname, s.surface)
                    if key in self._fixture_surfaces:
                        self._shape_surface[sid] = self._fixture_surfaces[key]

    def _build_object(self, k, model, name) -> None:
        oid = self._new_id()
        ent = builder.build_body(self.scene, model.shapes, name, "dynamic", translation(0, 0, -10.0 - k),
                                 density=model.density)
        V, F = body_mesh(model.shapes)
        info = ObjectInfo(oid, name, model.category, "object", model.pickupable, model.receptacle, False,
                          (int(ent.per_scene_id),), tuple(builder.visual_shape_ids(ent)), V, F, ent, index=k)
        self.infos[oid] = info
        self.objects.append(info)
        if model.receptacle:
            idx = len(self.surfaces)
            r = model.footprint_radius
            self.surfaces.append(SurfaceInfo(idx, f"{name}/{'top' if model.category == 'Plate' else 'inside'}", oid, ent,
                                             translation(*surface_point(model)), (r * 0.7, r * 0.7), 0.3,
                                             on_object=True))
            ids = builder.visual_shape_ids(ent)
            visuals = builder.visual_groups(model.shapes)
            for sid, s in zip(ids, visuals):
                if s.surface is not None:
                    self._shape_surface[sid] = idx
        body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.set_linear_damping(0.5)
        body.set_angular_damping(0.5)

    def _build_lookups(self) -> None:
        """Dense tables from a render-shape id (``Segmentation`` channel 0) to object id / surface."""
        max_sid = max((sid for info in self.infos[1:] for sid in info.shape_ids), default=0)
        self.shape_to_object = np.zeros(max_sid + 1, dtype=np.int32)
        for info in self.infos[1:]:
            self.shape_to_object[list(info.shape_ids)] = info.id
        self.shape_to_surface = np.full(max_sid + 1, -1, dtype=np.int32)
        for sid, idx in self._shape_surface.items():
            self.shape_to_surface[sid] = idx
        n = len(self.infos)
        self.pickupable = np.zeros(n, dtype=bool)
        self.openable = np.zeros(n, dtype=bool)
        for info in self.infos[1:]:
            self.pickupable[info.id] = info.pickupable
            self.openable[info.id] = info.openable
        self.part_of_object = np.full(n, -1, dtype=np.int64)
        for k, p in enumerate(self.parts):
            self.part_of_object[p.object_id] = k
        self.object_index = np.full(n, -1, dtype=np.int64)
        for o in self.objects:
            self.object_index[o.id] = o.index
        self.surface_owner = np.array([s.owner for s in self.surfaces], dtype=np.int64)  # object id per surface

    def counter_runs(self) -> np.ndarray:
        """Receptacle index per surface at AI2-THOR's granularity: the tops of the counter modules
        (door and drawer cabinets) along one wall — same facing, same distance from the wall, same
        height — share one index, as one ``CounterTop`` spans a counter run; every other surface
        (sink basin, stove top, oven, shelf board, drawer, table, a bowl) has its own. Fixtures do
        not move, so this holds for the kitchen's lifetime."""
        keys: dict[tuple, int] = {}
        out = np.empty(len(self.surfaces), dtype=np.int64)
        for s in self.surfaces:
            fixture, _, name = s.name.rpartition("/")
            if name == "top" and fixture.split("_")[0] in ("cabinet", "drawers") and not s.on_object:
                T = s.T_world_surface
                facing = int(np.round(np.arctan2(T[1, 0], T[0, 0]) / (np.pi / 2))) % 4  # x: out of the wall
                off = float(T[:2, 0] @ T[:2, 3])  # the top's distance along its facing
                key = ("run", facing, round(off / 0.05), round(float(T[2, 3]) / 0.02))
            else:
                key = ("surface", s.index)
            out[s.index] = keys.setdefault(key, len(keys))
        return out

    @property
    def num_ids(self) -> int:
        """Number of object ids including 0 ("nothing")."""
        return len(self.infos)

    def info(self, name_or_id) -> ObjectInfo:
        """Look up an :class:`ObjectInfo` by id or by name."""
        if isinstance(name_or_id, (int, np.integer)):
            return self.infos[int(name_or_id)]
        for info in self.infos[1:]:
            if info.name == name_or_id:
                return info
        raise KeyError(f"no object named {name_or_id!r} in {self.spec.name}")

    # ------------------------------------------------------------------ state
    def part_q(self, k: int) -> float:
        p = self.parts[k]
        return float(p.articulation.qpos[p.joint_index])

    def part_is_open(self, k: int) -> bool:
        p = self.parts[k]
        span = p.open_q - p.closed_q
        return (self.part_q(k) - p.closed_q) / span > 0.3 if span != 0 else False

    def open_parts(self) -> np.ndarray:
        """Boolean per object id: the part is open (False for non-parts)."""
        out = np.zeros(self.num_ids, dtype=bool)
        for k, p in enumerate(self.parts):
            out[p.object_id] = self.part_is_open(k)
        return out

    def surface_open(self, open_parts: np.ndarray | None = None) -> np.ndarray:
        """Boolean per surface: not enclosed, or one of its doors/drawers is open; and, for the surface
        of a movable receptacle, that receptacle stands upright (an upside-down bowl holds nothing)."""
        open_parts = self.open_parts() if open_parts is None else open_parts
        return np.array([(not s.enclosed_by or bool(open_parts[list(s.enclosed_by)].any()))
                         and (not s.on_object or clutter.is_upright(s.entity.pose.to_transformation_matrix()))
                         for s in self.surfaces], dtype=bool)

    def object_poses(self) -> np.ndarray:
        """(num_ids, 4, 4) float32 pose of every id (identity for id 0). Do not modify.

        Cached: poses only change through :meth:`initialize`, :meth:`set_part`, :meth:`settle`
        and :meth:`_set_object_pose` (which mark the cache stale) and for the ids in
        ``self.moving_ids`` (the carried objects), which are re-read on every call.
        """
        if self._poses is None or self._poses_stale:
            out = np.tile(np.eye(4, dtype=np.float32), (self.num_ids, 1, 1))
            for info in self.infos[1:]:
                out[info.id] = info.entity.pose.to_transformation_matrix()
            self._poses, self._poses_stale = out, False
        for oid in self.moving_ids:
            self._poses[oid] = self.infos[oid].entity.pose.to_transformation_matrix()
        return self._poses

    def set_part(self, k: int, q: float) -> None:
        """Move door/drawer ``k`` to joint position ``q``; objects resting in it move along."""
        self._poses_stale = True
        p = self.parts[k]
        link_ent = self.infos[p.object_id].entity
        T_before = link_ent.pose.to_transformation_matrix()
        qpos = p.articulation.qpos.copy()
        qpos[p.joint_index] = q
        p.articulation.qpos = qpos
        p.articulation.qvel = np.zeros_like(qpos)
        p.articulation.active_joints[p.joint_index].set_drive_target(q)
        T_after = link_ent.pose.to_transformation_matrix()
        delta = T_after @ np.linalg.inv(T_before)
        for s in self.surfaces:
            if s.owner == p.object_id:
                for oi in np.flatnonzero(self.support == s.index):
                    self._set_object_pose(int(oi), delta @ self.objects[oi].T_world_obj)

    def _set_object_pose(self, index: int, T: np.ndarray) -> None:
        self._poses_stale = True
        ent = self.objects[index].entity
        ent.set_pose(sapien.Pose(T))
        body = ent.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        if not body.kinematic:
            body.set_linear_velocity([0.0, 0.0, 0.0])
            body.set_angular_velocity([0.0, 0.0, 0.0])
            body.wake_up()  # a sleeping body would skip the settle steps (history-dependent results)

    def settle(self, steps: int) -> None:
        """Run ``steps`` physics steps (objects fall and come to rest)."""
        self._poses_stale = True
        for _ in range(steps):
            self.scene.step()

    # ------------------------------------------------------------------ episodes
    def initialize(self, rng: np.random.Generator, enclosed_fraction: float | None = None,
                   placement: str = "spread", lying_fraction: float = 0.0) -> None:
        """Close every door and drawer, and place every object on a receptacle surface.

        Random placement honours each surface's size and clearance; ``enclosed_fraction`` of the
        objects (``None``: the scene's own ``spec.enclosed_fraction``) go inside closed cabinets,
        drawers and the fridge; the rest go on open surfaces (inside only if no open surface fits):
        uniformly over them (``placement="spread"``) or packed into clusters against the back of a
        few of them (``"clutter"``, :mod:`imap.sim.clutter`). ``lying_fraction`` of the objects
        that can lie stably rest upside down or on their side. Fixed placements (hand-made scenes)
        are used as given.

        No physics runs here: objects are placed at their exact resting height (their frame's
        origin is the centre of their base) and put to sleep. A PhysX scene keeps internal state
        between steps (contact caches, first-step effects), so settling at reset would make the
        world depend slightly on earlier episodes; this way an episode seed alone decides it.
        """
        if placement not in clutter.PLACEMENTS:
            raise ValueError(f"placement must be one of {', '.join(clutter.PLACEMENTS)}, got {placement!r}")
        self.moving_ids = []
        for k, p in enumerate(self.parts):
            self.set_part(k, p.closed_q)
        for o in self.objects:
            body = o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            body.set_kinematic(False)
        self.support[:] = -1
        placed: dict[int, list[tuple[float, float, float]]] = {}
        self._placed = placed
        fixed = {p.index: p for p in self.spec.fixed_placements}
        frac = self.spec.enclosed_fraction if enclosed_fraction is None else float(enclosed_fraction)
        fixture_surfaces = [s for s in self.surfaces if not s.on_object]
        if placement == "clutter":
            self._place_clutter(rng, fixed, fixture_surfaces, placed, frac, float(lying_fraction))
        else:
            for oi in range(len(self.objects)):
                model = self.spec.objects[oi]
                if oi in fixed:
                    fp = fixed[oi]
                    si = self._fixture_surfaces[(fp.fixture, fp.surface)]
                    pose = self.surfaces[si].T_world_surface @ translation(fp.u, fp.v, _REST_GAP) @ rot_z(fp.yaw)
                    r, rest = model.footprint_radius, None
                else:
                    rest = self._lying(rng, oi, lying_fraction)
                    si, pose = self._sample_placement(rng, model, fixture_surfaces, placed, frac, rest)
                    r = model.footprint_radius if rest is None else rest.radius
                placed.setdefault(si, []).append((*clutter.footprint_xy(pose, rest), r))
                self.support[oi] = si
                self._set_object_pose(int(oi), pose)
        for o in self.objects:
            o.entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).put_to_sleep()

    def _lying(self, rng, oi: int, lying_fraction: float) -> clutter.Resting | None:
        """The resting frame of object ``oi`` if it is drawn to lie (``None``: upright). Draws from
        ``rng`` only when ``lying_fraction > 0``, so that the default placement's stream is unchanged."""
        if lying_fraction <= 0:
            return None
        R = clutter.lying_rotation(self.spec.objects[oi].category, rng)
        if R is None or rng.random() >= lying_fraction:
            return None
        return clutter.resting(self._hull_vertices[oi], R)

    def _place_clutter(self, rng, fixed, fixture_surfaces, placed, enclosed_fraction: float,
                       lying_fraction: float) -> None:
        """``placement="clutter"``: see :mod:`imap.sim.clutter`."""
        open_ = [s for s in fixture_surfaces if not s.enclosed_by]
        enclosed = [s for s in fixture_surfaces if s.enclosed_by]
        clusters = clutter.cluster_surfaces(rng, open_)
        anchors = {s.index: float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)) for s in clusters}
        heights = np.array([m.height for m in self.spec.objects]) + rng.uniform(0, 0.02, len(self.spec.objects))
        for oi in np.argsort(heights, kind="stable"):  # smallest first: they take the back rows
            oi = int(oi)
            model = self.spec.objects[oi]
            if oi in fixed:
                fp = fixed[oi]
                si = self._fixture_surfaces[(fp.fixture, fp.surface)]
                pose = self.surfaces[si].T_world_surface @ translation(fp.u, fp.v, _REST_GAP) @ rot_z(fp.yaw)
                rest = None
                r = model.footprint_radius
            else:
                rest = self._lying(rng, oi, lying_fraction) or clutter.resting(self._hull_vertices[oi])
                r = rest.radius
                si = pose = None
                if enclosed and enclosed_fraction > 0 and rng.random() < enclosed_fraction:
                    si, pose = self._sample_placement(rng, model, enclosed, placed, 1.0, rest)
                else:
                    fits = [s for s in clusters if s.clearance >= rest.height + 0.01
                            and min(s.half_extent) >= r + 0.005]
                    w = np.array([s.area * (clutter.CLUSTER_BOOST if clutter.is_high_or_sink(s) else 1.0)
                                  for s in fits])
                    picks = rng.choice(len(fits), size=min(3, len(fits)), replace=False, p=w / w.sum()) if fits else []
                    for k in picks:
                        s = fits[int(k)]
                        spot = self._pack(rng, s, r, rest, placed, anchors)
                        if spot is not None:
                            si, pose = s.index, clutter.place_on(s, *spot, rng.uniform(0, 2 * np.pi), rest)
                            break
                    if pose is None:  # the clusters are full: anywhere, as the spread placement
                        try:
                            si, pose = self._sample_placement(rng, model, fixture_surfaces, placed,
                                                              enclosed_fraction, rest)
                        except clutter.PlacementError:
                            # a crowded kitchen, where uniform sampling misses the free spots: pack it into
                            # any open surface (the packing finds a spot wherever one is left)
                            for k in rng.permutation(len(open_)):
                                s = open_[int(k)]
                                spot = self._pack(rng, s, r, rest, placed, anchors, grid=True)
                                if spot is not None:
                                    si, pose = s.index, clutter.place_on(s, *spot, rng.uniform(0, 2 * np.pi), rest)
                                    break
                            if pose is None:
                                raise
            placed.setdefault(si, []).append((*clutter.footprint_xy(pose, rest), r))
            self.support[oi] = si
            self._set_object_pose(oi, pose)
        self._nest(rng, placed)

    def _pack(self, rng, s, r: float, rest: clutter.Resting, placed, anchors, grid: bool = False
              ) -> tuple[float, float] | None:
        """A packed spot on surface ``s`` (:func:`imap.sim.clutter.clutter_spot`) given this episode's
        footprints ``placed`` (world x, y); a surface without an anchor yet gets one."""
        if s.index not in anchors:
            anchors[s.index] = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0))
        T_s_w = np.linalg.inv(s.T_world_surface)
        local = [(*(T_s_w @ np.array([x, y, s.T_world_surface[2, 3], 1.0]))[:2], pr)
                 for x, y, pr in placed.get(s.index, [])]
        return clutter.clutter_spot(rng, s, r, rest.height, local, anchors[s.index], grid=grid)

    def _nest(self, rng, placed) -> None:
        """Put :data:`~imap.sim.clutter.NEST_SHARE` of the small objects into the upright vessels (bowl:
        one object, pot and pan: two) standing on fixtures, where each fits as ``put`` would let it."""
        from imap.sim.objects import SIZE_CLASS

        slots = []  # (surface, offset (u, v) in the vessel's surface frame, vessel footprint radius)
        for s in self.surfaces:
            if not s.on_object:
                continue
            vi = self.info(s.owner).index
            cat = self.spec.objects[vi].category
            if cat not in clutter.NEST_CAPACITY or not clutter.is_upright(self.objects[vi].T_world_obj):
                continue
            if self.support[vi] < 0 or self.surfaces[int(self.support[vi])].on_object:
                continue
            rv = self.spec.objects[vi].footprint_radius
            n = clutter.NEST_CAPACITY[cat]
            phase = rng.uniform(0, 2 * np.pi)
            for j in range(n):
                off = (0.0, 0.0) if n == 1 else (0.35 * rv * np.cos(phase + np.pi * j), 0.35 * rv * np.sin(phase + np.pi * j))
                slots.append((s, off, rv / n if n > 1 else rv, self.spec.objects[vi].height))
        order = rng.permutation(len(slots))
        slots = [slots[int(i)] for i in order]
        small = [oi for oi, m in enumerate(self.spec.objects) if SIZE_CLASS.get(m.category) == "small"
                 and clutter.is_upright(self.objects[oi].T_world_obj) and self.support[oi] >= 0
                 and not self.surfaces[int(self.support[oi])].on_object]
        for oi in small:
            if not slots or rng.random() >= clutter.NEST_SHARE:
                continue
            m = self.spec.objects[oi]
            for k, (s, off, room, hv) in enumerate(slots):
                if m.footprint_radius <= 0.85 * room and m.height < 2.5 * hv:
                    old = int(self.support[oi])
                    T_old = self.objects[oi].T_world_obj
                    d = [np.hypot(p[0] - T_old[0, 3], p[1] - T_old[1, 3]) for p in placed[old]]
                    placed[old].pop(int(np.argmin(d)))
                    self.support[oi] = s.index
                    self._set_object_pose(oi, s.T_world_surface @ translation(off[0], off[1], _REST_GAP)
                                          @ rot_z(rng.uniform(0, 2 * np.pi)))
                    slots.pop(k)
                    break

    def replace_object(self, oi: int, rng: np.random.Generator) -> None:
        """Move object ``oi`` to a free spot on an open surface, upright (the spread placement): for
        an object that no reachable pose can take (:meth:`imap.sim.world.KitchenWorld.reset`)."""
        si_old = int(self.support[oi])
        T_old = self.objects[oi].T_world_obj
        rest = None
        if self._placed.get(si_old):  # forget its old footprint (the nearest entry on its surface)
            d = [np.hypot(p[0] - T_old[0, 3], p[1] - T_old[1, 3]) for p in self._placed[si_old]]
            self._placed[si_old].pop(int(np.argmin(d)))
        open_ = [s for s in self.surfaces if not s.on_object and not s.enclosed_by]
        model = self.spec.objects[oi]
        try:
            si, pose = self._sample_placement(rng, model, open_, self._placed, 0.0)
        except clutter.PlacementError:  # crowded: pack it wherever a spot is left
            rest, pose = clutter.resting(self._hull_vertices[oi]), None
            for k in rng.permutation(len(open_)):
                spot = self._pack(rng, open_[int(k)], rest.radius, rest, self._placed, {}, grid=True)
                if spot is not None:
                    si, pose = open_[int(k)].index, clutter.place_on(open_[int(k)], *spot, rng.uniform(0, 2 * np.pi), rest)
                    break
            if pose is None:
                raise
        self._placed.setdefault(si, []).append((*clutter.footprint_xy(pose, rest), model.footprint_radius))
        self.support[oi] = si
        self._set_object_pose(int(oi), pose)
        self.objects[oi].entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).put_to_sleep()

    def _sample_placement(self, rng, model, surfaces, placed, enclosed_fraction: float,
                          rest: clutter.Resting | None = None):
        """A uniform spot on a surface that fits (``rest``: the object lies in that resting frame)."""
        r, h = (model.footprint_radius, model.height) if rest is None else (rest.radius, rest.height)
        fits = [s for s in surfaces if s.clearance >= h + 0.01 and min(s.half_extent) >= r + 0.005]
        if not fits:
            raise clutter.PlacementError(f"no surface in {self.spec.name} fits a {model.category} (r={r:.3f}, h={h:.3f})")
        enclosed = [s for s in fits if s.enclosed_by]
        open_ = [s for s in fits if not s.enclosed_by]
        pools = [enclosed, open_] if (enclosed and rng.random() < enclosed_fraction) else [open_, enclosed]
        for pool in pools:
            if not pool:
                continue
            w = np.array([s.area for s in pool])
            for _ in range(12):
                s = pool[int(rng.choice(len(pool), p=w / w.sum()))]
                hx, hy = s.half_extent[0] - r, s.half_extent[1] - r
                T_s = s.T_world_surface
                for _ in range(8):
                    u, v = rng.uniform(-hx, hx), rng.uniform(-hy, hy)
                    if rest is None:
                        pose = T_s @ translation(u, v, _REST_GAP) @ rot_z(rng.uniform(0, 2 * np.pi))
                    else:
                        pose = clutter.place_on(s, u, v, rng.uniform(0, 2 * np.pi), rest)
                    x, y = clutter.footprint_xy(pose, rest)
                    if all(np.hypot(x - px, y - py) >= r + pr + 0.01 for px, py, pr in placed.get(s.index, [])):
                        return s.index, pose
        raise clutter.PlacementError(f"could not place a {model.category} in {self.spec.name}: surfaces full")

    def close(self) -> None:
        """Release the SAPIEN scene."""
        self.scene = None
        self.infos = [None]
        self.objects, self.surfaces, self.parts, self._articulations = [], [], [], []
