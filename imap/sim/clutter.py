"""The cluttered world's object placement (``env.placement: clutter``) and resting orientations
(``env.lying_fraction``), as pure numpy over a kitchen's surfaces.

Today's placement (``spread``) scatters objects uniformly over all open surfaces: nothing hides
anything, and looking alone sees ~95 % of every object (docs/results.md). The cluttered placement
makes the paper's AI2-THOR clutter instead, drawn per episode from the episode's generator:

* **clusters**: the objects of an episode go onto a few surfaces only (about a third of the open
  ones, at least two, drawn by area), packed 5 mm apart around one back corner of each surface;
* **against the back**: positions are drawn from the surface's back edge (the wall side: a fixture's
  local ``-x``) forwards, and objects are placed smallest first, so small objects end up against
  the backsplash or the shelf's back panel with the larger ones in front of them;
* **sinks and high shelves**: sink basins and shelf boards above 1.2 m are three times as likely
  to be a cluster surface as their area alone says;
* **lying objects** (``lying_fraction``, with either placement): vessels (bowl, cup, mug, pot, pan,
  plate) upside down, boxy objects (box, book, bread, sponge) on their side — orientations they
  rest in stably, so nothing rolls away when a neighbour is taken. Round objects (bottles, fruit)
  stay upright.

Every object stays takeable: :class:`~imap.sim.world.KitchenWorld` checks each placed object with
:func:`imap.sim.visibility.takeable` and re-places one that no reachable pose can take.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imap.sim.spec import rot_x, rot_z, translation

PLACEMENTS = ("spread", "clutter")


class PlacementError(ValueError):
    """A kitchen's objects cannot be placed as the world's options ask (no surface fits an object, the
    surfaces are full, or an object no reachable pose can take stays so after re-placing it)."""

#: categories that rest stably upside down (vessels on their rim) or on their side (boxy objects)
UPSIDE_DOWN = frozenset({"Bowl", "Cup", "Mug", "Pot", "Pan", "Plate"})
ON_SIDE = frozenset({"Box", "Book", "Bread", "DishSponge"})

CLUSTER_SHARE = 0.2  # share of the open surfaces that hold the episode's clusters
CLUSTER_BOOST = 30.0  # weight factor (by area) of sink basins and high shelf boards when an object picks a surface
NEST_SHARE = 1.0  # share of the small objects put inside an upright bowl, pot or pan (while one has room)
NEST_CAPACITY = {"Bowl": 1, "Pot": 2, "Pan": 2}  # small objects per vessel
HIGH_SHELF_Z = 1.2  # m: a surface above this is a high shelf
GAP = 0.003  # m between packed objects
REST_GAP = 0.0005  # m between an object's lowest point and its surface


@dataclass(frozen=True)
class Resting:
    """How an object rests: ``T_base_obj`` maps the object's frame into a frame whose origin is on
    the surface below the centre of its footprint (z up), ``radius`` is its footprint radius there."""

    T_base_obj: np.ndarray
    radius: float
    height: float
    lying: bool


def resting(vertices: np.ndarray, R: np.ndarray | None = None) -> Resting:
    """The resting frame of a body whose vertices (its frame) are ``vertices``, rotated by ``R``
    (4x4, ``None``: upright): lowest point on the surface, footprint centred."""
    R = np.eye(4) if R is None else R
    P = np.asarray(vertices, np.float64) @ R[:3, :3].T
    lo, hi = P.min(axis=0), P.max(axis=0)
    c = (lo[:2] + hi[:2]) / 2
    radius = float(np.linalg.norm(P[:, :2] - c, axis=1).max())
    T = translation(-c[0], -c[1], -lo[2]) @ R
    return Resting(T, radius, float(hi[2] - lo[2]), R is not None and not np.allclose(R, np.eye(4)))


def lying_rotation(category: str, rng: np.random.Generator) -> np.ndarray | None:
    """A stable lying orientation for ``category`` (``None``: it stays upright)."""
    if category in UPSIDE_DOWN:
        return rot_x(np.pi)
    if category in ON_SIDE:
        return rot_x(np.pi / 2 * (1 if rng.random() < 0.5 else -1))
    return None


def is_upright(T_world_obj: np.ndarray, tol: float = 0.9) -> bool:
    """The object's z axis points up (within ~25 degrees)."""
    return bool(T_world_obj[2, 2] > tol)


def is_high_or_sink(surface) -> bool:
    return surface.name.endswith("/basin") or surface.T_world_surface[2, 3] > HIGH_SHELF_Z


def cluster_surfaces(rng: np.random.Generator, surfaces: list) -> list:
    """The surfaces that hold this episode's clusters: every sink basin and high shelf board, and
    about :data:`CLUSTER_SHARE` of the others (at least two), drawn without replacement by area."""
    high = [s for s in surfaces if is_high_or_sink(s)]
    low = [s for s in surfaces if not is_high_or_sink(s)]
    if len(low) > 2:
        w = np.array([s.area for s in low])
        n = max(2, int(np.ceil(CLUSTER_SHARE * len(low))))
        low = [low[int(i)] for i in sorted(rng.choice(len(low), size=n, replace=False, p=w / w.sum()))]
    return sorted(high + low, key=lambda s: s.index)


def clutter_spot(rng: np.random.Generator, s, r: float, h: float, placed: list, anchor: float,
                 directions: int = 24, grid: bool = False) -> tuple[float, float] | None:
    """A free spot ``(u, v)`` on surface ``s`` for a footprint of radius ``r``, packed into the cluster
    that grows from the back corner at ``v = anchor * half-width`` (``u`` = the back edge, ``-u``), or
    ``None`` when the surface is full.

    The candidates are the back corner itself and, around every footprint already on the surface,
    the spots that touch it (:data:`GAP` apart) in ``directions`` directions; the free one nearest the
    corner wins (ties broken by a little noise from ``rng``). Objects so end up in touching rows
    against the back and the anchor side: they hide one another's sides, and the back row hides behind
    the front one. ``grid``: when none of those is free, also try a 2 cm grid over the surface (for
    a crowded kitchen, where the free room is not next to an object)."""
    hx, hy = s.half_extent[0] - r, s.half_extent[1] - r
    if hx < 0 or hy < 0 or s.clearance < h + 0.01:
        return None
    corner = np.array([-hx, float(np.clip(anchor * hy, -hy, hy))])
    cand = [corner]
    if placed:
        P = np.asarray(placed, np.float64)
        a = np.linspace(0, 2 * np.pi, directions, endpoint=False)
        ring = np.stack([np.cos(a), np.sin(a)], axis=1)
        cand.extend((P[:, None, :2] + (P[:, None, 2:3] + r + GAP) * ring[None]).reshape(-1, 2))
    C = np.asarray(cand)
    C = C[(np.abs(C[:, 0]) <= hx + 1e-9) & (np.abs(C[:, 1]) <= hy + 1e-9)]
    if placed and len(C):
        d = np.linalg.norm(C[:, None, :] - P[None, :, :2], axis=2) - P[None, :, 2] - r
        C = C[(d >= GAP - 1e-6).all(axis=1)]
    if not len(C) and grid:
        gu, gv = np.meshgrid(np.arange(-hx, hx + 1e-9, 0.02), np.arange(-hy, hy + 1e-9, 0.02), indexing="ij")
        C = np.stack([gu.ravel(), gv.ravel()], axis=1)
        if placed:
            d = np.linalg.norm(C[:, None, :] - P[None, :, :2], axis=2) - P[None, :, 2] - r
            C = C[(d >= GAP - 1e-6).all(axis=1)]
    if not len(C):
        return None
    score = np.abs(C[:, 0] - corner[0]) + np.abs(C[:, 1] - corner[1]) + rng.uniform(0, 0.01, len(C))
    u, v = C[int(np.argmin(score))]
    return float(u), float(v)


def footprint_xy(T_world_obj: np.ndarray, rest: Resting | None) -> tuple[float, float]:
    """World ``(x, y)`` of the centre of an object's footprint (its origin when upright)."""
    if rest is None:
        return float(T_world_obj[0, 3]), float(T_world_obj[1, 3])
    c = T_world_obj @ np.linalg.inv(rest.T_base_obj)
    return float(c[0, 3]), float(c[1, 3])


def place_on(s, u: float, v: float, yaw: float, rest: Resting) -> np.ndarray:
    """``T_world_obj`` of an object resting at ``(u, v)`` on surface ``s`` with ``yaw``."""
    return s.T_world_surface @ translation(u, v, REST_GAP) @ rot_z(yaw) @ rest.T_base_obj
