"""Turns the pure-data :mod:`imap.sim.spec` descriptions into SAPIEN entities.

The only module (with :mod:`imap.sim.kitchen`) that knows SAPIEN's builder API. Render shapes are
attached in the order of the visual shapes of a body, so ``render_shapes[i]`` of a built entity
belongs to the i-th visual :class:`~imap.sim.spec.Shape`; :func:`visual_shape_ids` relies on it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sapien

from imap.sim.spec import Shape

_MATERIALS: dict[tuple, sapien.render.RenderMaterial] = {}


def render_material(color: Sequence[float]) -> sapien.render.RenderMaterial:
    """A (cached) matte render material of ``color`` (RGBA)."""
    key = tuple(round(float(c), 4) for c in color)
    mat = _MATERIALS.get(key)
    if mat is None:
        mat = sapien.render.RenderMaterial(base_color=list(key), roughness=0.8, metallic=0.0)
        _MATERIALS[key] = mat
    return mat


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted per-vertex normals of a triangle mesh, (V, 3) float32."""
    v = vertices.astype(np.float64)
    f = triangles.astype(np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], face_n)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(norm, 1e-12)).astype(np.float32)


def _mesh_render_shape(s: Shape) -> sapien.render.RenderShapeTriangleMesh:
    uvs = np.zeros((len(s.vertices), 2), dtype=np.float32)
    shape = sapien.render.RenderShapeTriangleMesh(
        s.vertices, s.triangles, vertex_normals(s.vertices, s.triangles), uvs, render_material(s.color)
    )
    shape.local_pose = sapien.Pose(s.T_body_shape)
    return shape


class MeshActorBuilder(sapien.ActorBuilder):
    """An actor builder that also takes in-memory triangle meshes as visuals.

    SAPIEN 3's builder only records mesh visuals from files; this one keeps the visual shapes in
    declaration order (meshes and primitives interleaved) so that ``render_shapes[i]`` is the
    i-th visual shape.
    """

    def __init__(self):
        super().__init__()
        self.imap_visuals: list[Shape] = []

    def build_render_component(self):
        component = sapien.render.RenderBodyComponent()
        prim = iter(super().build_render_component().render_shapes) if self.visual_records else iter(())
        for s in self.imap_visuals:
            component.attach(_mesh_render_shape(s) if s.kind == "mesh" else next(prim))
        return component

    def build_entity(self):
        entity = sapien.Entity()
        if self.imap_visuals:
            entity.add_component(self.build_render_component())
        entity.add_component(self.build_physx_component())
        entity.name = self.name
        return entity


def add_shapes(builder: sapien.ActorBuilder, shapes: Sequence[Shape], material=None) -> None:
    """Add visual and collision records for ``shapes`` to an actor or link builder.

    Mesh visuals need a :class:`MeshActorBuilder` (links are built from primitives only).
    """
    visuals = [s for s in shapes if s.visual]
    if any(s.kind == "mesh" for s in visuals):
        if not isinstance(builder, MeshActorBuilder):
            raise TypeError("mesh visuals need a MeshActorBuilder (articulation links take primitives only)")
    if isinstance(builder, MeshActorBuilder):
        builder.imap_visuals.extend(visuals)
    for s in shapes:
        pose = sapien.Pose(s.T_body_shape)
        if s.visual and s.kind != "mesh":
            mat = render_material(s.color)
            if s.kind == "box":
                builder.add_box_visual(pose=pose, half_size=s.half_size, material=mat)
            elif s.kind == "cylinder":
                builder.add_cylinder_visual(pose=pose, radius=s.radius, half_length=s.half_length, material=mat)
            elif s.kind == "sphere":
                builder.add_sphere_visual(pose=pose, radius=s.radius, material=mat)
        if s.collide:
            if s.kind == "box":
                builder.add_box_collision(pose=pose, half_size=s.half_size, material=material)
            elif s.kind == "cylinder":
                builder.add_cylinder_collision(pose=pose, radius=s.radius, half_length=s.half_length,
                                               material=material)
            elif s.kind == "sphere":
                builder.add_sphere_collision(pose=pose, radius=s.radius, material=material)
            elif s.kind == "mesh":
                builder.collision_records.append(_convex_record(s, material))


def _convex_record(s: Shape, material):
    """A convex-hull collision record built from in-memory vertices (no mesh file)."""
    from sapien.wrapper.actor_builder import CollisionShapeRecord

    record = CollisionShapeRecord(type="box", pose=sapien.Pose(s.T_body_shape), material=material)
    record._imap_vertices = s.vertices  # consumed by the patched build_physx_component below
    return record


def patch_convex_meshes(builder: sapien.ActorBuilder) -> None:
    """Make ``builder`` turn ``_convex_record`` entries into convex-mesh collision shapes."""
    records = [r for r in builder.collision_records if hasattr(r, "_imap_vertices")]
    if not records:
        return
    builder.collision_records = [r for r in builder.collision_records if not hasattr(r, "_imap_vertices")]
    original = builder.build_physx_component

    def build_physx_component(*args, **kwargs):
        component = original(*args, **kwargs)
        for r in records:
            mat = r.material or sapien.physx.get_default_material()
            shape = sapien.physx.PhysxCollisionShapeConvexMesh(r._imap_vertices, [1.0, 1.0, 1.0], mat)
            shape.local_pose = r.pose
            shape.set_collision_groups(builder.collision_groups)
            shape.set_density(r.density)
            component.attach(shape)
        return component

    builder.build_physx_component = build_physx_component


def build_body(scene: sapien.Scene, shapes: Sequence[Shape], name: str, body_type: str,
               T_world_body: np.ndarray, density: float = 500.0, material=None) -> sapien.Entity:
    """Build one rigid body (``"static"``, ``"dynamic"`` or ``"kinematic"``) from ``shapes``."""
    builder = MeshActorBuilder()
    builder.set_scene(scene)
    add_shapes(builder, shapes, material)
    for r in builder.collision_records:
        r.density = density
    patch_convex_meshes(builder)
    builder.set_physx_body_type(body_type)
    builder.set_initial_pose(sapien.Pose(T_world_body))
    return builder.build(name=name)


def visual_shape_ids(entity: sapien.Entity) -> list[int]:
    """``per_scene_id`` of each render shape of ``entity``, in declaration order."""
    comp = entity.find_component_by_type(sapien.render.RenderBodyComponent)
    if comp is None:
        return []
    return [int(s.per_scene_id) for s in comp.render_shapes]
