"""Turns the pure-data :mod:`imap.sim.spec` descriptions into SAPIEN entities.

The only module (with :mod:`imap.sim.kitchen`) that knows SAPIEN's builder API.

Draw calls dominate lavapipe's cost at 80x80 (a view of the counters with ~300 render shapes took
3–5x longer than a view of a wall), so each body's visual shapes are merged into one triangle mesh
per (colour, receptacle surface) group: a cabinet carcass of ten panels is one draw call. Render
shapes are attached in the order of :func:`visual_groups`, so ``render_shapes[i]`` of a built
entity belongs to the i-th group; :func:`visual_shape_ids` relies on it. Collision shapes are
unaffected (primitives stay primitives).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sapien
from sapien.wrapper.articulation_builder import ArticulationBuilder, LinkBuilder

from imap.sim.geometry import shape_mesh
from imap.sim.spec import Shape, mesh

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


def visual_groups(shapes: Sequence[Shape]) -> list[Shape]:
    """The visual shapes of a body merged into one mesh per (colour, surface) group, in order of
    first appearance. A group of one shape is returned as it is."""
    groups: dict[tuple, list[Shape]] = {}
    for s in shapes:
        if s.visual:
            groups.setdefault((tuple(round(c, 4) for c in s.color), s.surface), []).append(s)
    out = []
    for (color, surface), members in groups.items():
        if len(members) == 1:
            out.append(members[0])
            continue
        Vs, Fs, o = [], [], 0
        for s in members:
            V, F = shape_mesh(s, segments=16)
            Vs.append(V)
            Fs.append(F + o)
            o += len(V)
        out.append(mesh(np.concatenate(Vs), np.concatenate(Fs), color=color, collide=False, surface=surface))
    return out


def _render_shape(s: Shape) -> sapien.render.RenderShape:
    mat = render_material(s.color)
    if s.kind == "mesh":
        uvs = np.zeros((len(s.vertices), 2), dtype=np.float32)
        shape = sapien.render.RenderShapeTriangleMesh(s.vertices, s.triangles, vertex_normals(s.vertices, s.triangles),
                                                      uvs, mat)
    elif s.kind == "box":
        shape = sapien.render.RenderShapeBox(s.half_size, mat)
    elif s.kind == "cylinder":
        shape = sapien.render.RenderShapeCylinder(s.radius, s.half_length, mat)
    else:
        shape = sapien.render.RenderShapeSphere(s.radius, mat)
    shape.local_pose = sapien.Pose(s.T_body_shape)
    return shape


class _ImapVisuals:
    """Builder mixin: visuals come from :class:`Shape` objects (meshes included), in order."""

    def init_visuals(self) -> None:
        self.imap_visuals: list[Shape] = []
        self.imap_convex: list[tuple[np.ndarray, sapien.Pose, float]] = []

    def add_imap_visual(self, s: Shape) -> None:
        self.imap_visuals.append(s)
        if not self.visual_records:
            self.visual_records.append(None)  # SAPIEN only builds a render component when this is non-empty

    def build_render_component(self):
        component = sapien.render.RenderBodyComponent()
        for s in self.imap_visuals:
            component.attach(_render_shape(s))
        return component

    def build_physx_component(self, *args, **kwargs):
        component = super().build_physx_component(*args, **kwargs)
        for vertices, pose, density in self.imap_convex:
            shape = sapien.physx.PhysxCollisionShapeConvexMesh(vertices, [1.0, 1.0, 1.0],
                                                               sapien.physx.get_default_material())
            shape.local_pose = pose
            shape.set_collision_groups(self.collision_groups)
            shape.set_density(density)
            component.attach(shape)
        return component


class MeshActorBuilder(_ImapVisuals, sapien.ActorBuilder):
    """An actor builder whose visuals are :class:`Shape` objects (see module docstring)."""

    def __init__(self):
        super().__init__()
        self.init_visuals()


class MeshLinkBuilder(_ImapVisuals, LinkBuilder):
    """A link builder whose visuals are :class:`Shape` objects."""

    def __init__(self, index: int, parent):
        super().__init__(index, parent)
        self.init_visuals()


class MeshArticulationBuilder(ArticulationBuilder):
    """An articulation builder that makes :class:`MeshLinkBuilder` links."""

    def create_link_builder(self, parent: LinkBuilder | None = None) -> MeshLinkBuilder:
        if self.link_builders:
            assert parent and parent in self.link_builders
        builder = MeshLinkBuilder(len(self.link_builders), parent)
        self.link_builders.append(builder)
        return builder


def add_shapes(builder: _ImapVisuals, shapes: Sequence[Shape], density: float = 1000.0) -> None:
    """Add the visual groups and the collision shapes of ``shapes`` to ``builder``."""
    for s in visual_groups(shapes):
        builder.add_imap_visual(s)
    for s in shapes:
        if not s.collide:
            continue
        pose = sapien.Pose(s.T_body_shape)
        if s.kind == "box":
            builder.add_box_collision(pose=pose, half_size=s.half_size, density=density)
        elif s.kind == "cylinder":
            builder.add_cylinder_collision(pose=pose, radius=s.radius, half_length=s.half_length, density=density)
        elif s.kind == "sphere":
            builder.add_sphere_collision(pose=pose, radius=s.radius, density=density)
        elif s.kind == "mesh":
            builder.imap_convex.append((s.vertices, pose, density))


def build_body(scene: sapien.Scene, shapes: Sequence[Shape], name: str, body_type: str,
               T_world_body: np.ndarray, density: float = 500.0) -> sapien.Entity:
    """Build one rigid body (``"static"``, ``"dynamic"`` or ``"kinematic"``) from ``shapes``."""
    builder = MeshActorBuilder()
    builder.set_scene(scene)
    add_shapes(builder, shapes, density)
    builder.set_physx_body_type(body_type)
    builder.set_initial_pose(sapien.Pose(T_world_body))
    return builder.build(name=name)


def visual_shape_ids(entity: sapien.Entity) -> list[int]:
    """``per_scene_id`` of each render shape of ``entity``, in :func:`visual_groups` order."""
    comp = entity.find_component_by_type(sapien.render.RenderBodyComponent)
    if comp is None:
        return []
    return [int(s.per_scene_id) for s in comp.render_shapes]


__all__ = ["MeshActorBuilder", "MeshArticulationBuilder", "add_shapes", "build_body",
           "render_material", "visual_groups", "visual_shape_ids"]
