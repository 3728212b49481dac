"""Furniture of a kitchen as pure data: counters, cabinets with doors and drawers, a fridge, a sink,
a stove, wall cabinets, open shelves, a table, chairs and stools, and the room itself.

Each generator returns a :class:`FixtureSpec` in the fixture's own frame: origin on the floor at
the centre of its footprint, **x pointing out of the wall towards the room** (the front), y to the
left when facing the fixture's front from the room... (i.e. y along the wall), z up. A fixture with
more than one link becomes a SAPIEN articulation with a fixed root; joints act about/along the x
axis of their joint frame (SAPIEN's convention).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from imap.sim.spec import Shape, box, cylinder, axis_z, rot_y, rot_z, translation

JointType = Literal["fixed", "revolute", "prismatic"]

PANEL = 0.018  # cabinet panel thickness (m)
GAP = 0.004  # clearance between moving parts and the carcass (m)


@dataclass
class Surface:
    """A receptacle surface: where objects can be placed (randomly at reset, or by ``put``).

    Attributes:
        name: unique within its fixture; the visual shape with ``Shape.surface == name`` renders it.
        link: index of the link that carries the surface.
        T_link_surface: pose of the centre of the top face (z up) in the link frame.
        half_extent: half sizes (x, y) of the usable top face.
        clearance: the tallest object that fits above it (m).
        enclosed_by: indices of links (doors, drawers) whose opening reveals it; empty = always open.
    """

    name: str
    link: int
    T_link_surface: np.ndarray
    half_extent: tuple[float, float]
    clearance: float
    enclosed_by: tuple[int, ...] = ()


@dataclass
class LinkSpec:
    """One rigid link of a fixture.

    Attributes:
        name: link name, unique within the fixture.
        shapes: the link's shapes in the link frame.
        parent: parent link index (``None`` for the root).
        joint: joint type to the parent.
        T_parent_joint / T_child_joint: joint frame in the parent and in this link (axis = x).
        limits: joint limits (rad or m).
        closed_q / open_q: joint positions of the closed and fully open states.
        category: AI2-THOR style category of a movable part (``"CabinetDoor"``, ``"Drawer"``...).
    """

    name: str
    shapes: list[Shape]
    parent: int | None = None
    joint: JointType = "fixed"
    T_parent_joint: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_child_joint: np.ndarray = field(default_factory=lambda: np.eye(4))
    limits: tuple[float, float] = (0.0, 0.0)
    closed_q: float = 0.0
    open_q: float = 0.0
    category: str = ""

    @property
    def openable(self) -> bool:
        return self.joint in ("revolute", "prismatic")


@dataclass
class FixtureSpec:
    """A piece of furniture (or the room) placed in the world.

    Attributes:
        name: unique name in the kitchen (``"counter_3"``).
        category: ``"Cabinet"``, ``"Fridge"``, ``"Sink"``, ``"Stove"``, ``"Table"``, ...
        links: link 0 is the root (static); more links make an articulation.
        surfaces: receptacle surfaces.
        T_world_fixture: pose in the world.
        footprint: half extents (x, y) of the floor footprint in the fixture frame (blocks the agent),
            or ``None`` when the fixture does not stand on the floor where the agent walks.
        structure: the room shell (floor, walls, ceiling) rather than furniture.
    """

    name: str
    category: str
    links: list[LinkSpec]
    surfaces: list[Surface] = field(default_factory=list)
    T_world_fixture: np.ndarray = field(default_factory=lambda: np.eye(4))
    footprint: tuple[float, float] | None = None
    structure: bool = False

    def placed(self, T_world_fixture: np.ndarray, name: str | None = None) -> "FixtureSpec":
        self.T_world_fixture = T_world_fixture
        if name is not None:
            self.name = name
        return self


# --------------------------------------------------------------------------------------------
# building blocks


def _slab(cx, cy, cz, hx, hy, hz, color, **kw) -> Shape:
    return box((hx, hy, hz), translation(cx, cy, cz), color, **kw)


def _carcass(depth, width, z0, z1, color, back=True) -> list[Shape]:
    """An open-front box between heights z0 and z1 (bottom, top, sides, back panels)."""
    hd, hw, t = depth / 2, width / 2, PANEL / 2
    zc, hz = (z0 + z1) / 2, (z1 - z0) / 2
    shapes = [
        _slab(0, hw - t, zc, hd, t, hz, color),  # left side (+y)
        _slab(0, -hw + t, zc, hd, t, hz, color),  # right side
        _slab(0, 0, z1 - t, hd, hw, t, color),  # top
    ]
    if back:
        shapes.append(_slab(-hd + t, 0, zc, t, hw, hz, color))
    return shapes


def _door_link(name, parent, hinge_xyz, width, height, color, handle_color, hinge_left: bool,
               enclosed_category="CabinetDoor", thickness=PANEL) -> LinkSpec:
    """A revolute door hinged on a vertical edge at ``hinge_xyz`` (front plane of the carcass).

    The door panel extends from the hinge towards -y (left hinge) or +y (right hinge); it opens
    outwards to ~100 degrees.
    """
    sign = -1.0 if hinge_left else 1.0  # direction of the free edge along y
    t = thickness / 2
    panel = box((t, width / 2 - GAP, height / 2 - GAP), translation(t, sign * width / 2, 0), color)
    handle = box((0.012, 0.01, min(0.06, height / 5)),
                 translation(thickness + 0.012, sign * (width - 0.05), 0), handle_color)
    vertical = rot_y(-np.pi / 2)  # joint x axis -> world z
    hi = 1.75
    limits = (0.0, hi) if hinge_left else (-hi, 0.0)
    return LinkSpec(name, [panel, handle], parent=parent, joint="revolute",
                    T_parent_joint=translation(*hinge_xyz) @ vertical, T_child_joint=vertical,
                    limits=limits, closed_q=0.0, open_q=limits[1] if hinge_left else limits[0],
                    category=enclosed_category)


def _drawer_link(name, parent, depth, width, z0, height, front_x, color, handle_color) -> LinkSpec:
    """A drawer box on a prismatic joint along x; its frame sits at the front face, centred."""
    inner_d = depth - 2 * PANEL - 0.03
    hw = width / 2 - PANEL - GAP
    t = PANEL / 2
    zc = z0 + height / 2
    box_h = height * 0.7
    shapes = [
        _slab(-t, 0, zc, t, width / 2 - GAP, height / 2 - GAP, color),  # front panel
        box((0.012, min(0.08, width / 4), 0.01), translation(0.012, 0, zc + height * 0.15), handle_color),
        _slab(-PANEL - inner_d / 2, 0, z0 + GAP + t, inner_d / 2, hw, t, color, surface="inside"),  # bottom
        _slab(-PANEL - inner_d / 2, hw - t, z0 + box_h / 2 + GAP, inner_d / 2, t, box_h / 2, color),
        _slab(-PANEL - inner_d / 2, -hw + t, z0 + box_h / 2 + GAP, inner_d / 2, t, box_h / 2, color),
        _slab(-PANEL - inner_d + t, 0, z0 + box_h / 2 + GAP, t, hw, box_h / 2, color),  # back
    ]
    travel = inner_d * 0.8
    return LinkSpec(name, shapes, parent=parent, joint="prismatic", T_parent_joint=translation(front_x, 0, 0),
                    limits=(0.0, travel), closed_q=0.0, open_q=travel, category="Drawer")


def _drawer_surface(link_index, depth, width, z0, height) -> Surface:
    inner_d = depth - 2 * PANEL - 0.03
    return Surface(f"drawer{link_index}", link_index,
                   translation(-PANEL - inner_d / 2, 0, z0 + GAP + PANEL),
                   (inner_d / 2 - 0.01, width / 2 - PANEL - GAP - 0.01), clearance=height * 0.7 - 0.03,
                   enclosed_by=(link_index,))


def _rename_surface(link: LinkSpec, old: str, new: str) -> None:
    link.shapes = [Shape(**{**s.__dict__, "surface": new}) if s.surface == old else s for s in link.shapes]


# --------------------------------------------------------------------------------------------
# counters: one module per fixture


@dataclass
class CounterStyle:
    """Colours and dimensions shared by the counter modules of one kitchen."""

    body: tuple = (0.8, 0.8, 0.78, 1.0)
    front: tuple = (0.6, 0.45, 0.3, 1.0)
    top: tuple = (0.3, 0.3, 0.32, 1.0)
    handle: tuple = (0.75, 0.75, 0.78, 1.0)
    height: float = 0.9
    depth: float = 0.6
    toe: float = 0.1


def _countertop(style: CounterStyle, width: float) -> tuple[Shape, Surface]:
    hz = 0.02
    shape = _slab(0.02, 0, style.height - hz, style.depth / 2 + 0.02, width / 2, hz, style.top, surface="top")
    surf = Surface("top", 0, translation(0.02, 0, style.height), (style.depth / 2 - 0.04, width / 2 - 0.04),
                   clearance=0.45)
    return shape, surf


def base_cabinet(style: CounterStyle, width: float, n_doors: int = 1, hinge_left: bool = True) -> FixtureSpec:
    """A counter module with 1 or 2 revolute doors, an interior shelf and a countertop."""
    d, top_z = style.depth, style.height - 0.04
    shapes = _carcass(d, width, style.toe, top_z, style.body)
    shapes.append(_slab(0, 0, style.toe + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, style.body,
                        surface="inside"))
    top, top_surf = _countertop(style, width)
    shapes.append(top)
    links = [LinkSpec("body", shapes)]
    door_h = top_z - style.toe
    zc = style.toe + door_h / 2
    if n_doors == 1:
        y = width / 2 if hinge_left else -width / 2
        links.append(_door_link("door0", 0, (d / 2, y, zc), width, door_h, style.front, style.handle, hinge_left))
    else:
        links.append(_door_link("door0", 0, (d / 2, width / 2, zc), width / 2, door_h, style.front, style.handle, True))
        links.append(_door_link("door1", 0, (d / 2, -width / 2, zc), width / 2, door_h, style.front, style.handle, False))
    inside = Surface("inside", 0, translation(0, 0, style.toe + PANEL), (d / 2 - 0.05, width / 2 - PANEL - 0.03),
                     clearance=door_h - 0.06, enclosed_by=tuple(range(1, len(links))))
    return FixtureSpec("cabinet", "Cabinet", links, [top_surf, inside], footprint=(d / 2, width / 2))


def drawer_cabinet(style: CounterStyle, width: float, n_drawers: int = 3) -> FixtureSpec:
    """A counter module with a stack of drawers on prismatic joints."""
    d, top_z = style.depth, style.height - 0.04
    shapes = _carcass(d, width, style.toe, top_z, style.body)
    shapes.append(_slab(0, 0, style.toe + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, style.body))
    top, top_surf = _countertop(style, width)
    shapes.append(top)
    links = [LinkSpec("body", shapes)]
    surfaces = [top_surf]
    h = (top_z - style.toe - PANEL) / n_drawers
    for k in range(n_drawers):
        z0 = style.toe + PANEL + k * h
        link = _drawer_link(f"drawer{k}", 0, d, width, z0, h, d / 2, style.front, style.handle)
        idx = len(links)
        _rename_surface(link, "inside", f"drawer{idx}")
        links.append(link)
        surfaces.append(_drawer_surface(idx, d, width, z0, h))
    return FixtureSpec("drawers", "Cabinet", links, surfaces, footprint=(d / 2, width / 2))


def sink_cabinet(style: CounterStyle, width: float) -> FixtureSpec:
    """A counter module with a basin cut into the countertop, a faucet and two doors below."""
    d, H = style.depth, style.height
    top_z = H - 0.2  # the basin hangs below the countertop
    shapes = _carcass(d, width, style.toe, top_z, style.body)
    shapes.append(_slab(0, 0, style.toe + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, style.body))
    bw, bd, depth_b = min(0.5, width - 0.16) / 2, 0.2, 0.16  # basin half width / half depth / depth
    metal = (0.72, 0.74, 0.76, 1.0)
    hz, cx = 0.02, 0.04
    # countertop around the hole
    front_hd = (d / 2 + 0.02 - (cx + bd)) / 2
    back_hd = ((cx - bd) - (-d / 2)) / 2
    shapes += [
        _slab(cx + bd + front_hd, 0, H - hz, front_hd, width / 2, hz, style.top),
        _slab(-d / 2 + back_hd, 0, H - hz, back_hd, width / 2, hz, style.top),
        _slab(cx, (width / 2 + bw) / 2, H - hz, bd, (width / 2 - bw) / 2, hz, style.top),
        _slab(cx, -(width / 2 + bw) / 2, H - hz, bd, (width / 2 - bw) / 2, hz, style.top),
    ]
    zb = H - depth_b
    shapes += [
        _slab(cx, 0, zb - 0.005, bd, bw, 0.005, metal, surface="basin"),
        _slab(cx + bd - 0.005, 0, zb + depth_b / 2, 0.005, bw, depth_b / 2, metal),
        _slab(cx - bd + 0.005, 0, zb + depth_b / 2, 0.005, bw, depth_b / 2, metal),
        _slab(cx, bw - 0.005, zb + depth_b / 2, bd, 0.005, depth_b / 2, metal),
        _slab(cx, -bw + 0.005, zb + depth_b / 2, bd, 0.005, depth_b / 2, metal),
        # faucet: a column and a spout
        cylinder(0.015, 0.12, axis_z(translation(-d / 2 + 0.06, 0, H + 0.12)), metal),
        box((0.09, 0.012, 0.012), translation(-d / 2 + 0.14, 0, H + 0.23), metal),
    ]
    # apron between the doors and the countertop
    shapes.append(_slab(d / 2 - PANEL / 2, 0, (top_z + H - 0.04) / 2, PANEL / 2, width / 2, (H - 0.04 - top_z) / 2,
                        style.front))
    links = [LinkSpec("body", shapes)]
    door_h = top_z - style.toe
    zc = style.toe + door_h / 2
    links.append(_door_link("door0", 0, (d / 2, width / 2, zc), width / 2, door_h, style.front, style.handle, True))
    links.append(_door_link("door1", 0, (d / 2, -width / 2, zc), width / 2, door_h, style.front, style.handle, False))
    surfaces = [Surface("basin", 0, translation(cx, 0, zb), (bd - 0.03, bw - 0.03), clearance=0.4)]
    return FixtureSpec("sink", "Sink", links, surfaces, footprint=(d / 2, width / 2))


def stove(style: CounterStyle, width: float, rng: np.random.Generator) -> FixtureSpec:
    """A stove: oven front with a revolute (bottom-hinged) door, a dark cooktop with four burners."""
    d, H = style.depth, style.height
    steel = (0.55, 0.56, 0.58, 1.0)
    black = (0.06, 0.06, 0.07, 1.0)
    top_z = H - 0.04
    shapes = _carcass(d, width, style.toe, top_z, steel)
    shapes.append(_slab(0, 0, style.toe + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, steel, surface="oven"))
    shapes.append(_slab(0.02, 0, H - 0.02, d / 2 + 0.02, width / 2, 0.02, black, surface="top"))
    for bx in (-0.12, 0.12):
        for by in (-width / 4, width / 4):
            shapes.append(cylinder(0.07, 0.004, axis_z(translation(bx, by, H + 0.004)), (0.2, 0.2, 0.22, 1.0)))
    # control strip
    shapes.append(_slab(d / 2 - 0.01, 0, top_z - 0.05, 0.01, width / 2, 0.05, black))
    links = [LinkSpec("body", shapes)]
    door_h = top_z - 0.1 - style.toe
    # bottom-hinged door: joint x axis along +y so that positive q tips the top outwards
    horizontal = rot_z(np.pi / 2)
    t = PANEL / 2
    panel = box((t, width / 2 - GAP, door_h / 2 - GAP), translation(t, 0, door_h / 2), black)
    handle = box((0.012, width / 2 - 0.06, 0.01), translation(PANEL + 0.012, 0, door_h - 0.05), steel)
    links.append(LinkSpec("oven_door", [panel, handle], parent=0, joint="revolute",
                          T_parent_joint=translation(d / 2, 0, style.toe) @ horizontal, T_child_joint=horizontal,
                          limits=(0.0, 1.45), closed_q=0.0, open_q=1.45, category="OvenDoor"))
    surfaces = [
        Surface("top", 0, translation(0.02, 0, H), (d / 2 - 0.04, width / 2 - 0.04), clearance=0.45),
        Surface("oven", 0, translation(0, 0, style.toe + PANEL), (d / 2 - 0.06, width / 2 - PANEL - 0.03),
                clearance=door_h - 0.06, enclosed_by=(1,)),
    ]
    return FixtureSpec("stove", "Stove", links, surfaces, footprint=(d / 2, width / 2))


def fridge(width: float, height: float, color: tuple, handle_color: tuple, hinge_left: bool) -> FixtureSpec:
    """A tall fridge with one revolute door and inner shelves."""
    d = 0.7
    shapes = _carcass(d, width, 0.05, height, color)
    shapes.append(_slab(0, 0, 0.05 + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, color, surface="shelf0"))
    shapes.append(_slab(0, 0, 0.025, d / 2, width / 2, 0.025, (0.2, 0.2, 0.2, 1.0)))  # plinth
    inner = (1.0, 1.0, 1.0, 1.0)
    levels = [0.05 + PANEL] + [0.05 + (height - 0.05) * f for f in (0.3, 0.55, 0.78)]
    for k, z in enumerate(levels[1:], start=1):
        shapes.append(_slab(0, 0, z - PANEL / 2, d / 2 - PANEL, width / 2 - PANEL, PANEL / 2, inner,
                            surface=f"shelf{k}"))
    links = [LinkSpec("body", shapes)]
    door_h = height - 0.05
    y = width / 2 if hinge_left else -width / 2
    door = _door_link("door", 0, (d / 2, y, 0.05 + door_h / 2), width, door_h, color, handle_color, hinge_left,
                      enclosed_category="FridgeDoor", thickness=0.04)
    links.append(door)
    surfaces = []
    for k, z in enumerate(levels):
        top = levels[k + 1] - PANEL if k + 1 < len(levels) else height - PANEL
        surfaces.append(Surface(f"shelf{k}", 0, translation(0, 0, z), (d / 2 - 0.06, width / 2 - PANEL - 0.03),
                                clearance=top - z - 0.03, enclosed_by=(1,)))
    return FixtureSpec("fridge", "Fridge", links, surfaces, footprint=(d / 2 + 0.04, width / 2))


def wall_cabinet(width: float, z0: float, height: float, color: tuple, front: tuple, handle: tuple,
                 n_doors: int) -> FixtureSpec:
    """A wall-mounted cabinet (bottom at ``z0``) with revolute doors and one inner shelf."""
    d = 0.35
    shapes = _carcass(d, width, z0, z0 + height, color)
    shapes.append(_slab(0, 0, z0 + PANEL / 2, d / 2, width / 2 - PANEL, PANEL / 2, color, surface="inside"))
    zs = z0 + height * 0.5
    shapes.append(_slab(0, 0, zs, d / 2 - PANEL, width / 2 - PANEL, PANEL / 2, color, surface="shelf"))
    links = [LinkSpec("body", shapes)]
    zc = z0 + height / 2
    if n_doors == 1:
        links.append(_door_link("door0", 0, (d / 2, width / 2, zc), width, height, front, handle, True))
    else:
        links.append(_door_link("door0", 0, (d / 2, width / 2, zc), width / 2, height, front, handle, True))
        links.append(_door_link("door1", 0, (d / 2, -width / 2, zc), width / 2, height, front, handle, False))
    doors = tuple(range(1, len(links)))
    surfaces = [
        Surface("inside", 0, translation(0, 0, z0 + PANEL), (d / 2 - 0.04, width / 2 - PANEL - 0.03),
                clearance=height * 0.5 - PANEL - 0.02, enclosed_by=doors),
        Surface("shelf", 0, translation(0, 0, zs + PANEL / 2), (d / 2 - 0.04, width / 2 - PANEL - 0.03),
                clearance=height * 0.5 - 2 * PANEL - 0.02, enclosed_by=doors),
    ]
    return FixtureSpec("wall_cabinet", "Cabinet", links, surfaces, footprint=None)


def open_shelf(width: float, z_levels: list[float], depth: float, color: tuple) -> FixtureSpec:
    """Wall-mounted open shelf boards at ``z_levels`` with side brackets."""
    shapes, surfaces = [], []
    for k, z in enumerate(z_levels):
        shapes.append(_slab(0, 0, z - 0.012, depth / 2, width / 2, 0.012, color, surface=f"board{k}"))
        surfaces.append(Surface(f"board{k}", 0, translation(0, 0, z), (depth / 2 - 0.03, width / 2 - 0.04),
                                clearance=(z_levels[k + 1] - z - 0.05) if k + 1 < len(z_levels) else 0.35))
    zc = (z_levels[0] + z_levels[-1]) / 2 - 0.02
    hz = (z_levels[-1] - z_levels[0]) / 2 + 0.04
    for y in (width / 2 - 0.01, -width / 2 + 0.01):
        shapes.append(_slab(-depth / 4, y, zc, depth / 4, 0.01, hz, color))
    return FixtureSpec("shelf", "Shelf", [LinkSpec("body", shapes)], surfaces, footprint=None)


def table(length: float, width: float, height: float, color: tuple, leg_color: tuple) -> FixtureSpec:
    """A table (top and four legs); x is its width, y its length."""
    hz = 0.02
    shapes = [_slab(0, 0, height - hz, width / 2, length / 2, hz, color, surface="top")]
    for sx in (-1, 1):
        for sy in (-1, 1):
            shapes.append(_slab(sx * (width / 2 - 0.05), sy * (length / 2 - 0.05), (height - 2 * hz) / 2,
                                0.025, 0.025, (height - 2 * hz) / 2, leg_color))
    surf = Surface("top", 0, translation(0, 0, height), (width / 2 - 0.04, length / 2 - 0.04), clearance=0.6)
    return FixtureSpec("table", "DiningTable", [LinkSpec("body", shapes)], [surf], footprint=(width / 2, length / 2))


def chair(color: tuple, seat_h: float = 0.45) -> FixtureSpec:
    """A chair whose back is on its -x side (it faces +x)."""
    s = 0.21
    shapes = [_slab(0, 0, seat_h - 0.02, s, s, 0.02, color)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            shapes.append(_slab(sx * (s - 0.02), sy * (s - 0.02), (seat_h - 0.04) / 2, 0.018, 0.018,
                                (seat_h - 0.04) / 2, color))
    shapes.append(_slab(-s + 0.015, 0, seat_h + 0.22, 0.015, s, 0.2, color))
    return FixtureSpec("chair", "Chair", [LinkSpec("body", shapes)], [], footprint=(s, s))


def stool(color: tuple, seat_h: float = 0.65) -> FixtureSpec:
    """A round stool."""
    r = 0.17
    shapes = [cylinder(r, 0.025, axis_z(translation(0, 0, seat_h - 0.025)), color)]
    for a in np.linspace(0, 2 * np.pi, 4, endpoint=False) + np.pi / 4:
        shapes.append(cylinder(0.015, (seat_h - 0.05) / 2,
                               axis_z(translation(0.11 * np.cos(a), 0.11 * np.sin(a), (seat_h - 0.05) / 2)),
                               (0.3, 0.3, 0.3, 1.0)))
    return FixtureSpec("stool", "Stool", [LinkSpec("body", shapes)], [], footprint=(r, r))


def room(size_x: float, size_y: float, height: float, floor: tuple, wall: tuple, ceiling=(0.95, 0.95, 0.95, 1.0)
         ) -> FixtureSpec:
    """Floor, four walls and a ceiling of a ``size_x`` x ``size_y`` room; the frame is the room corner."""
    t = 0.05
    shapes = [
        _slab(size_x / 2, size_y / 2, -t, size_x / 2 + t, size_y / 2 + t, t, floor),
        _slab(size_x / 2, size_y / 2, height + t, size_x / 2 + t, size_y / 2 + t, t, ceiling),
        _slab(-t, size_y / 2, height / 2, t, size_y / 2 + 2 * t, height / 2, wall),
        _slab(size_x + t, size_y / 2, height / 2, t, size_y / 2 + 2 * t, height / 2, wall),
        _slab(size_x / 2, -t, height / 2, size_x / 2 + 2 * t, t, height / 2, wall),
        _slab(size_x / 2, size_y + t, height / 2, size_x / 2 + 2 * t, t, height / 2, wall),
    ]
    return FixtureSpec("room", "Room", [LinkSpec("shell", shapes)], [], footprint=None, structure=True)


def bookcase(width: float, depth: float, levels: list[float], top: float, color: tuple) -> FixtureSpec:
    """A freestanding shelf unit with closed sides and back; boards at ``levels``, a top at ``top``."""
    hw, hd, t = width / 2, depth / 2, PANEL / 2
    shapes = [
        _slab(0, hw - t, top / 2, hd, t, top / 2, color),
        _slab(0, -hw + t, top / 2, hd, t, top / 2, color),
        _slab(-hd + t, 0, top / 2, t, hw, top / 2, color),
        _slab(0, 0, top - t, hd, hw, t, color),
    ]
    surfaces = []
    for k, z in enumerate(levels):
        shapes.append(_slab(0, 0, z - t, hd, hw - PANEL, t, color, surface=f"board{k}"))
        nxt = levels[k + 1] - PANEL if k + 1 < len(levels) else top - PANEL
        surfaces.append(Surface(f"board{k}", 0, translation(PANEL / 2, 0, z), (hd - PANEL / 2 - 0.01, hw - PANEL - 0.01),
                                clearance=nxt - z - 0.005))
    return FixtureSpec("bookcase", "Shelf", [LinkSpec("body", shapes)], surfaces, footprint=(hd, hw))
