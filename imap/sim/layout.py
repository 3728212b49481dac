"""Procedural kitchen layouts: a seed becomes a :class:`KitchenSpec` (pure data, no SAPIEN).

A kitchen is a rectangular room whose back wall (and, depending on the seed, one or two side walls)
carries a run of counter modules: door cabinets, drawer stacks, a sink, a stove and a fridge at
the end of a run; wall cabinets or open shelves hang above the back run; a table with chairs or
stools stands in the middle. Sizes, module order and colours vary with the seed.

The object set (categories, sizes, colours) is part of the scene; where each object lies is drawn
per episode by :mod:`imap.sim.kitchen`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from imap.sim import fixtures as fx
from imap.sim.grid import Footprint, NavGrid
from imap.sim.objects import CATEGORIES, make_object
from imap.sim.spec import ObjectModel, rot_z, translation

# the categories a kitchen draws its objects from (all of the catalog), with a relative weight
_COMMON = {"Apple": 2, "Bowl": 2, "Mug": 2, "Plate": 2, "Cup": 1.5, "Tomato": 1.5, "Potato": 1.5, "Egg": 1,
           "Bread": 1, "Pan": 1, "Pot": 1, "Knife": 1, "Spoon": 1, "Fork": 1, "Spatula": 1, "SaltShaker": 1,
           "PepperShaker": 1, "SoapBottle": 1, "DishSponge": 1, "CreditCard": 1, "Kettle": 0.7, "Book": 0.8,
           "Lettuce": 0.8, "WineBottle": 0.7, "Box": 0.5}


def stable_seed(name: str) -> int:
    """A process-independent 32-bit seed from a name (Python's ``hash`` is salted per process)."""
    return zlib.crc32(name.encode("utf-8")) & 0xFFFFFFFF


@dataclass
class FixedPlacement:
    """A hand-set placement of object ``index`` on ``(fixture, surface)`` at local (u, v), yaw."""

    index: int
    fixture: str
    surface: str
    u: float
    v: float
    yaw: float = 0.0


@dataclass
class KitchenSpec:
    """Everything needed to build one kitchen.

    Attributes:
        name: scene name (``"kitchen_train_07"``).
        seed: layout seed.
        size: room size (x, y) in metres.
        wall_height: room height.
        fixtures: furniture and the room shell, placed in the world.
        objects: the scene's movable objects.
        object_names: unique names of ``objects``.
        fixed_placements: placements that every episode uses (else random).
        enclosed_fraction: share of objects placed inside closed cabinets, drawers and the fridge.
        groups: named groups of object indices (``{"hidden": [...], "occluders": [...]}``).
        light: ambient light level.
    """

    name: str
    seed: int
    size: tuple[float, float]
    wall_height: float
    fixtures: list[fx.FixtureSpec]
    objects: list[ObjectModel]
    object_names: list[str]
    fixed_placements: list[FixedPlacement] = field(default_factory=list)
    enclosed_fraction: float = 0.25
    groups: dict[str, list[int]] = field(default_factory=dict)
    light: float = 0.45

    def footprints(self) -> list[Footprint]:
        out = []
        for f in self.fixtures:
            if f.footprint is None:
                continue
            T = f.T_world_fixture
            yaw = float(np.arctan2(T[1, 0], T[0, 0]))
            out.append(Footprint(float(T[0, 3]), float(T[1, 3]), yaw, *f.footprint))
        return out

    def nav_grid(self, cell: float = 0.25, agent_radius: float = 0.2) -> NavGrid:
        return NavGrid(self.size, self.footprints(), cell=cell, agent_radius=agent_radius)


def _color(rng, base, spread=0.08):
    c = np.clip(np.asarray(base[:3]) + rng.uniform(-spread, spread, 3), 0, 1)
    return (*map(float, c), 1.0)


_WOODS = [(0.55, 0.38, 0.24), (0.7, 0.55, 0.38), (0.35, 0.25, 0.18), (0.85, 0.84, 0.8), (0.3, 0.4, 0.5),
          (0.45, 0.55, 0.45), (0.9, 0.9, 0.88)]
_TOPS = [(0.25, 0.25, 0.27), (0.85, 0.83, 0.8), (0.55, 0.5, 0.45), (0.15, 0.15, 0.15), (0.7, 0.72, 0.74)]
_FLOORS = [(0.55, 0.5, 0.45), (0.7, 0.68, 0.62), (0.4, 0.35, 0.3), (0.62, 0.6, 0.6), (0.5, 0.42, 0.35)]
_WALLS = [(0.92, 0.9, 0.85), (0.85, 0.88, 0.9), (0.9, 0.85, 0.78), (0.8, 0.85, 0.8), (0.95, 0.95, 0.95)]


def _counter_run(rng, style, length, with_fridge, with_sink, with_stove, fridge_end):
    """A list of (module kind, width) filling ``length`` along a wall."""
    modules = []
    if with_fridge:
        modules.append(("fridge", round(float(rng.uniform(0.7, 0.85)), 2)))
    specials = (["sink"] if with_sink else []) + (["stove"] if with_stove else [])
    used = sum(w for _, w in modules)
    widths = []
    for s in specials:
        widths.append((s, 0.8 if s == "sink" else 0.7))
    while True:
        total = used + sum(w for _, w in widths)
        remain = length - total
        if remain < 0.4:
            break
        w = float(rng.choice([0.4, 0.5, 0.6, 0.8]))
        if w > remain:
            w = round(remain, 2) if remain <= 0.9 else 0.4
        kind = "drawers" if rng.random() < 0.35 else "cabinet"
        widths.append((kind, w))
    order = rng.permutation(len(widths))
    body = [widths[k] for k in order]
    return (modules + body) if fridge_end == 0 else (body + modules)


def _build_module(kind, width, style, rng, colors) -> fx.FixtureSpec:
    if kind == "fridge":
        return fx.fridge(width, float(rng.uniform(1.7, 1.95)), colors["fridge"], colors["handle"],
                         hinge_left=bool(rng.random() < 0.5))
    if kind == "sink":
        return fx.sink_cabinet(style, width)
    if kind == "stove":
        return fx.stove(style, width, rng)
    if kind == "drawers":
        return fx.drawer_cabinet(style, width, n_drawers=int(rng.integers(2, 4)))
    return fx.base_cabinet(style, width, n_doors=1 if width <= 0.5 else 2, hinge_left=bool(rng.random() < 0.5))


def _wall_frame(wall: str, s: float, offset: float, size) -> np.ndarray:
    """Pose of a module whose back touches ``wall`` at along-wall coordinate ``s`` (its centre).

    ``offset`` is the distance of the module's centre from the wall (half its depth).
    """
    sx, sy = size
    if wall == "back":  # y = sy, faces -y
        return translation(s, sy - offset, 0) @ rot_z(-np.pi / 2)
    if wall == "left":  # x = 0, faces +x
        return translation(offset, s, 0) @ rot_z(0.0)
    if wall == "right":  # x = sx, faces -x
        return translation(sx - offset, s, 0) @ rot_z(np.pi)
    raise ValueError(wall)


def _objects(rng, count) -> tuple[list[ObjectModel], list[str]]:
    cats = [c for c in _COMMON if c in CATEGORIES]
    w = np.array([_COMMON[c] for c in cats], dtype=float)
    chosen = list(rng.choice(cats, size=count, p=w / w.sum()))
    # every kitchen has at least one of the main receptacle categories
    for must in ("Bowl", "Plate", "Pan"):
        if must in cats and must not in chosen:
            chosen[int(rng.integers(count))] = must
    models, names, seen = [], [], {}
    for c in chosen:
        seen[c] = seen.get(c, 0) + 1
        models.append(make_object(c, rng))
        names.append(f"{c}_{seen[c]}")
    return models, names


def generate_kitchen(name: str, seed: int | None = None, n_objects: tuple[int, int] = (22, 30)) -> KitchenSpec:
    """Generate a kitchen layout from ``seed`` (default: derived from ``name``)."""
    seed = stable_seed(name) if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    for _attempt in range(20):
        spec = _try_kitchen(name, seed, rng, n_objects)
        grid = spec.nav_grid()
        if grid.num_reachable >= 40 and grid.num_reachable >= 0.35 * grid.nx * grid.ny:
            return spec
    raise RuntimeError(f"could not generate a navigable kitchen for {name!r} (seed {seed})")


def _wall_units(rng, style, back_spans, room: tuple[float, float], add) -> None:
    """Wall cabinets or open shelves above the back run's modules (not above the fridge)."""
    sx, sy = room
    z0 = round(float(rng.uniform(1.45, 1.6)), 3)
    for kind, s0, w in back_spans:
        if kind == "fridge" or rng.random() < 0.25:
            continue
        if rng.random() < 0.65:
            f = fx.wall_cabinet(w, z0, 0.7, style.body, style.front, style.handle, n_doors=1 if w <= 0.5 else 2)
            add(f, _wall_frame("back", s0 + w / 2, 0.35 / 2, (sx, sy)))
        else:
            levels = [z0 + 0.05, z0 + 0.4]
            f = fx.open_shelf(w, levels, 0.3, style.front)
            add(f, _wall_frame("back", s0 + w / 2, 0.15, (sx, sy)))


def _table_and_seats(rng, style, room: tuple[float, float], side: str, add) -> None:
    """A table with chairs or stools in the free middle of the room (most kitchens)."""
    sx, sy = room
    margin_back = sy - style.depth - 1.0
    tl, tw = round(float(rng.uniform(0.9, 1.4)), 2), round(float(rng.uniform(0.65, 0.9)), 2)
    yaw = float(rng.choice([0.0, np.pi / 2]))
    ext_x, ext_y = (tw / 2, tl / 2) if yaw == 0.0 else (tl / 2, tw / 2)
    lo_x = (style.depth + 1.0 + ext_x) if side in ("left", "both") else (1.0 + ext_x)
    hi_x = (sx - style.depth - 1.0 - ext_x) if side in ("right", "both") else (sx - 1.0 - ext_x)
    lo_y, hi_y = 1.0 + ext_y, margin_back - ext_y
    if lo_x <= hi_x and lo_y <= hi_y and rng.random() < 0.9:
        cx, cy = float(rng.uniform(lo_x, hi_x)), float(rng.uniform(lo_y, hi_y))
        tcol = _color(rng, _WOODS[int(rng.integers(len(_WOODS)))], 0.05)
        add(fx.table(tl, tw, round(float(rng.uniform(0.72, 0.78)), 3), tcol, tcol),
            translation(cx, cy, 0) @ rot_z(yaw))
        use_stools = rng.random() < 0.35
        seat_col = _color(rng, _WOODS[int(rng.integers(len(_WOODS)))], 0.05)
        # seats along the table's long sides (table frame: y is its length)
        for k in range(int(rng.integers(2, 5))):
            side_sign = 1 if k % 2 == 0 else -1
            along = (-tl / 4 if k < 2 else tl / 4) if tl > 1.0 else 0.0
            if tl <= 1.0 and k >= 2:
                break
            local = np.array([side_sign * (tw / 2 + 0.28), along, 0.0, 1.0])
            p = translation(cx, cy, 0) @ rot_z(yaw) @ local
            seat = fx.stool(seat_col) if use_stools else fx.chair(seat_col)
            face = yaw + (np.pi if side_sign > 0 else 0.0)  # chairs face the table (+x of the chair)
            add(seat, translation(p[0], p[1], 0) @ rot_z(face))


def _try_kitchen(name, seed, rng, n_objects) -> KitchenSpec:
    sx = round(float(rng.uniform(4.0, 6.0)) * 4) / 4
    sy = round(float(rng.uniform(3.5, 5.0)) * 4) / 4
    style = fx.CounterStyle(
        body=_color(rng, _WOODS[int(rng.integers(len(_WOODS)))], 0.05),
        front=_color(rng, _WOODS[int(rng.integers(len(_WOODS)))], 0.06),
        top=_color(rng, _TOPS[int(rng.integers(len(_TOPS)))], 0.04),
        handle=_color(rng, (0.7, 0.7, 0.72), 0.1),
        height=round(float(rng.uniform(0.86, 0.94)), 3),
        depth=round(float(rng.uniform(0.55, 0.65)), 3),
    )
    colors = {"fridge": _color(rng, (0.9, 0.9, 0.9), 0.06), "handle": style.handle}
    fixtures: list[fx.FixtureSpec] = [
        fx.room(sx, sy, 2.6, _color(rng, _FLOORS[int(rng.integers(len(_FLOORS)))], 0.04),
                _color(rng, _WALLS[int(rng.integers(len(_WALLS)))], 0.03))
    ]
    counter = 0

    def add(f: fx.FixtureSpec, T: np.ndarray):
        nonlocal counter
        counter += 1
        fixtures.append(f.placed(T, f"{f.name}_{counter}"))

    side = str(rng.choice(["left", "right", "both", "none"], p=[0.4, 0.25, 0.2, 0.15]))
    fridge_wall = "back" if side == "none" or rng.random() < 0.5 else ("left" if side in ("left", "both") else "right")
    back_fridge_end = int(rng.integers(2))
    # back run spans the whole back wall
    back = _counter_run(rng, style, sx, fridge_wall == "back", True, side == "none" or rng.random() < 0.5,
                        back_fridge_end)
    if not any(k == "drawers" for k, _ in back):  # every kitchen has drawers (prismatic joints)
        j = next((i for i, (k, _) in enumerate(back) if k == "cabinet"), None)
        if j is not None:
            back[j] = ("drawers", back[j][1])
    stove_on_back = any(k == "stove" for k, _ in back)
    s = 0.0
    back_spans = []
    for kind, w in back:
        depth = 0.7 if kind == "fridge" else style.depth
        f = _build_module(kind, w, style, rng, colors)
        add(f, _wall_frame("back", s + w / 2, depth / 2, (sx, sy)))
        back_spans.append((kind, s, w))
        s += w
    for wall in (["left", "right"] if side == "both" else [side] if side in ("left", "right") else []):
        length = sy - style.depth - float(rng.uniform(0.6, 1.4))
        if length < 0.8:
            continue
        run = _counter_run(rng, style, length, fridge_wall == wall, False, not stove_on_back, 1)
        stove_on_back = stove_on_back or any(k == "stove" for k, _ in run)
        t = sy - 0.72  # start below the back run (fridges are 0.7 deep) and go towards y = 0
        for kind, w in run:
            depth = 0.7 if kind == "fridge" else style.depth
            f = _build_module(kind, w, style, rng, colors)
            add(f, _wall_frame(wall, t - w / 2, depth / 2, (sx, sy)))
            t -= w
    _wall_units(rng, style, back_spans, (sx, sy), add)
    _table_and_seats(rng, style, (sx, sy), side, add)
    n = int(rng.integers(n_objects[0], n_objects[1] + 1))
    objects, names = _objects(rng, n)
    return KitchenSpec(name, seed, (sx, sy), 2.6, fixtures, objects, names, light=float(rng.uniform(0.4, 0.55)))
