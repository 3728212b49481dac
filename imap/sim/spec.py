"""Pure-data descriptions of what a kitchen is made of (no SAPIEN here).

Everything the simulator builds is first described with these dataclasses, so that layouts and
object models can be generated, tested and hashed without a renderer, and so that the exact
ground-truth geometry (for mapping metrics) comes from the same description as the rendered one.

Conventions:
    * Poses are 4x4 homogeneous matrices named ``T_<parent>_<child>`` (``T_obj_shape`` maps points
      from the shape's frame into the object's frame). World frame: z up, metres.
    * An object's frame has its origin at the centre of its base (z = 0 is the plane it rests on).
    * A cylinder's axis is its local **x** axis (SAPIEN's convention); use :func:`axis_z` to stand it up.
    * Colours are linear RGBA in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from imap.geometry import rot_x, rot_y, rot_z, translation  # noqa: F401 (re-exported: the pose helpers)

ShapeKind = Literal["box", "cylinder", "sphere", "mesh"]


def axis_z(T: np.ndarray | None = None) -> np.ndarray:
    """``T`` followed by a rotation that maps a cylinder's local x axis onto z (stands it up)."""
    R = rot_y(-np.pi / 2)
    return R if T is None else T @ R


@dataclass(frozen=True, eq=False)
class Shape:
    """One primitive or mesh of a body, in the body's frame.

    Attributes:
        kind: ``"box"``, ``"cylinder"`` (axis = local x), ``"sphere"`` or ``"mesh"``.
        T_body_shape: pose of the shape in its body's frame (4x4).
        half_size: box half extents (x, y, z).
        radius: cylinder or sphere radius.
        half_length: cylinder half length along its local x axis.
        vertices: (V, 3) float32 mesh vertices, for ``kind="mesh"``.
        triangles: (F, 3) uint32 mesh faces (counter-clockwise seen from outside), for ``kind="mesh"``.
        color: RGBA in [0, 1].
        visual: rendered (and part of the ground-truth mesh).
        collide: takes part in physics. A mesh collides through its convex hull, so hollow meshes
            (bowls, pans) set ``collide=False`` and add invisible box colliders instead.
        surface: name of the receptacle surface this shape is, or ``None``. A surface shape is a
            put target: the top face of the shape is where objects are placed.
    """

    kind: ShapeKind
    T_body_shape: np.ndarray = field(default_factory=lambda: np.eye(4))
    half_size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    half_length: float = 0.0
    vertices: np.ndarray | None = None
    triangles: np.ndarray | None = None
    color: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    visual: bool = True
    collide: bool = True
    surface: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("box", "cylinder", "sphere", "mesh"):
            raise ValueError(f"Shape.kind must be box, cylinder, sphere or mesh, got {self.kind!r}")
        if self.kind == "mesh" and (self.vertices is None or self.triangles is None):
            raise ValueError("a mesh Shape needs vertices and triangles")
        if np.shape(self.T_body_shape) != (4, 4):
            raise ValueError(f"T_body_shape must be 4x4, got shape {np.shape(self.T_body_shape)}")


def box(half_size, T=None, color=(0.7, 0.7, 0.7, 1.0), **kw) -> Shape:
    """A box shape with half extents ``half_size`` at pose ``T``."""
    return Shape("box", np.eye(4) if T is None else T, half_size=tuple(map(float, half_size)),
                 color=tuple(color), **kw)


def cylinder(radius, half_length, T=None, color=(0.7, 0.7, 0.7, 1.0), **kw) -> Shape:
    """A cylinder with its axis along the local x axis of ``T`` (use :func:`axis_z` to stand it up)."""
    return Shape("cylinder", np.eye(4) if T is None else T, radius=float(radius),
                 half_length=float(half_length), color=tuple(color), **kw)


def sphere(radius, T=None, color=(0.7, 0.7, 0.7, 1.0), **kw) -> Shape:
    """A sphere of ``radius`` centred at ``T``."""
    return Shape("sphere", np.eye(4) if T is None else T, radius=float(radius), color=tuple(color), **kw)


def mesh(vertices, triangles, T=None, color=(0.7, 0.7, 0.7, 1.0), **kw) -> Shape:
    """A triangle mesh shape (collides through its convex hull unless ``collide=False``)."""
    return Shape("mesh", np.eye(4) if T is None else T,
                 vertices=np.ascontiguousarray(vertices, dtype=np.float32),
                 triangles=np.ascontiguousarray(triangles, dtype=np.uint32), color=tuple(color), **kw)


@dataclass
class ObjectModel:
    """A pickupable (or movable receptacle) object, described in its own frame.

    The frame's origin is the centre of the object's base; z = 0 is its resting plane.

    Attributes:
        category: AI2-THOR style category name (``"Bowl"``, ``"Apple"``, ...).
        shapes: visual and collision shapes in the object frame.
        height: extent along z (metres).
        footprint_radius: radius of a circle in the xy-plane that contains the object (placement).
        pickupable: the agent can take it.
        receptacle: other objects can be put on/in it (bowls, pans, plates, ...). Its surface
            shape(s) carry ``surface=...``.
        density: kg/m^3 for the physics body.
    """

    category: str
    shapes: list[Shape]
    height: float
    footprint_radius: float
    pickupable: bool = True
    receptacle: bool = False
    density: float = 500.0
