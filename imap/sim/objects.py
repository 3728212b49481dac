"""The catalog of pickupable kitchen objects, generated procedurally as pure data (numpy only).

``make_object(category, rng)`` draws a size and colours from ``rng`` and returns an
:class:`~imap.sim.spec.ObjectModel` in the object's frame: origin at the centre of the bounding box's
base, z up, z = 0 the resting plane of both the visuals and the colliders.

Physics conventions (for the SAPIEN conversion):
    * Convex objects collide through their visual shape (boxes) or a mesh's convex hull.
    * Hollow vessels (:data:`HOLLOW`) are drawn as a two-sided lathe wall (a real inside and
      underside) with ``collide=False``; invisible boxes collide instead: a base slab (two boxes
      rotated 45 degrees) whose top is the inner floor, plus rings of wall boxes whose inner faces
      never enter the cavity, so that objects can rest inside.
    * Thin objects are at least 8 mm thick for stable contacts: the CreditCard is an 8 mm box (a real
      one is 0.76 mm), knives/cutlery/spatulas have thin visual blades inside invisible colliders
      that reach from z = 0 to >= 8 mm.
    * ``density`` (kg/m^3) applies to the collider volume. Thin-walled vessels use the material's
      density (ceramic, aluminium), solid-hull objects an effective density that gives a realistic mass.

Receptacles (:data:`RECEPTACLES`) mark their main visual shape with ``surface="inside"`` (vessels)
or ``surface="top"`` (Plate); :func:`surface_point` gives the point an object is put at.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from imap.sim import geometry, meshgen
from imap.sim.spec import ObjectModel, Shape, box, mesh, rot_y, rot_z, translation

CATEGORIES: tuple[str, ...] = (
    "Apple", "Book", "Bowl", "Box", "Bread", "ButterKnife", "CreditCard", "Cup", "DishSponge", "Egg",
    "Fork", "Kettle", "Knife", "Ladle", "Lettuce", "Mug", "Pan", "PepperShaker", "Plate", "Pot",
    "Potato", "SaltShaker", "SoapBottle", "Spatula", "Spoon", "Tomato", "WineBottle",
)

RECEPTACLES: frozenset[str] = frozenset({"Bowl", "Pan", "Plate", "Pot"})
"""Categories that other objects can be put in/on."""

HOLLOW: frozenset[str] = frozenset({"Bowl", "Cup", "Mug", "Pan", "Pot"})
"""Vessels with a visual inside and box colliders around their cavity."""

SIZE_CLASS: dict[str, str] = {
    # large: >= ~0.1 m tall and wide, can hide a small object behind it (occlusion scenes)
    **dict.fromkeys(("Box", "Bread", "Kettle", "Lettuce", "Pot"), "large"),
    **dict.fromkeys(("Book", "Bowl", "Cup", "Mug", "Pan", "Plate", "WineBottle"), "medium"),
    # small: hand-sized or flat, easily hidden
    **dict.fromkeys(("Apple", "ButterKnife", "CreditCard", "DishSponge", "Egg", "Fork", "Knife", "Ladle",
                     "PepperShaker", "Potato", "SaltShaker", "SoapBottle", "Spatula", "Spoon", "Tomato"),
                    "small"),
}

SIZE_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    # category: ((height min, max), (footprint_radius min, max)) in metres, at scale=None. The
    # footprint is measured from the bounding-box centre, so it includes handles.
    "Apple": ((0.062, 0.085), (0.035, 0.047)),
    "Book": ((0.019, 0.051), (0.093, 0.153)),
    "Bowl": ((0.026, 0.061), (0.061, 0.105)),
    "Box": ((0.150, 0.302), (0.142, 0.245)),
    "Bread": ((0.098, 0.143), (0.125, 0.163)),
    "ButterKnife": ((0.007, 0.009), (0.087, 0.106)),
    "CreditCard": ((0.007, 0.009), (0.050, 0.052)),
    "Cup": ((0.080, 0.122), (0.032, 0.044)),
    "DishSponge": ((0.024, 0.041), (0.053, 0.067)),
    "Egg": ((0.041, 0.047), (0.027, 0.032)),
    "Fork": ((0.007, 0.009), (0.080, 0.095)),
    "Kettle": ((0.160, 0.215), (0.089, 0.116)),
    "Knife": ((0.015, 0.021), (0.107, 0.151)),
    "Ladle": ((0.045, 0.071), (0.132, 0.166)),
    "Lettuce": ((0.105, 0.175), (0.067, 0.100)),
    "Mug": ((0.086, 0.103), (0.051, 0.063)),
    "Pan": ((0.053, 0.108), (0.175, 0.237)),
    "PepperShaker": ((0.069, 0.101), (0.015, 0.023)),
    "Plate": ((0.017, 0.027), (0.099, 0.137)),
    "Pot": ((0.110, 0.162), (0.117, 0.155)),
    "Potato": ((0.042, 0.064), (0.037, 0.064)),
    "SaltShaker": ((0.069, 0.101), (0.015, 0.023)),
    "SoapBottle": ((0.116, 0.165), (0.028, 0.036)),
    "Spatula": ((0.013, 0.019), (0.105, 0.131)),
    "Spoon": ((0.007, 0.009), (0.083, 0.100)),
    "Tomato": ((0.049, 0.075), (0.030, 0.044)),
    "WineBottle": ((0.290, 0.322), (0.036, 0.042)),
}

_UTENSIL_T = 0.008  # minimum collider thickness of flat objects (m), for stable contacts


# --- small helpers ------------------------------------------------------------------------------

def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _color(rng: np.random.Generator, palette, jitter: float = 0.04, alpha: float = 1.0):
    """A palette entry (linear RGB) with a little per-object variation."""
    rgb = np.asarray(palette[int(rng.integers(len(palette)))], dtype=float)
    rgb = np.clip(rgb * (1.0 + rng.uniform(-jitter, jitter, 3) * 4) + rng.uniform(-jitter, jitter), 0, 1)
    return (*map(float, rgb), float(alpha))


def _mesh(VF, T=None, color=(0.7, 0.7, 0.7, 1.0), **kw) -> Shape:
    """A mesh shape whose sharp edges are unwelded (the builder shades with per-vertex normals)."""
    V, F = meshgen.split_creases(*VF)
    return mesh(V, F, T, color, **kw)


def _collider(half_size, T=None) -> Shape:
    return box(half_size, T, visual=False, collide=True)


def _slab_collider(lo, hi) -> Shape:
    """An invisible box collider spanning the axis-aligned bounds ``lo``..``hi``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = (lo + hi) / 2
    return _collider((hi - lo) / 2, translation(*c))


def _polygon_plate(poly_xy, z0: float, z1: float, color, **kw) -> Shape:
    """A flat convex part (blade, leaf) extruded from a counter-clockwise polygon."""
    poly = np.asarray(poly_xy, float)
    c = poly.mean(0)  # extrude fans from the origin, so centre the polygon on an interior point
    return _mesh(meshgen.extrude(poly - c, z0, z1), translation(c[0], c[1], 0.0), color, **kw)


def _bezier(p0, p1, p2, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    p0, p1, p2 = (np.asarray(p, float) for p in (p0, p1, p2))
    return (1 - s) ** 2 * p0 + 2 * s * (1 - s) * p1 + s ** 2 * p2


def _corner_wall(r0: float, R: float, H: float, corner: float) -> np.ndarray:
    """Outer (r, z) profile from the axis: flat bottom, rounded corner at r0, straight wall to (R, H)."""
    d = np.array([R - r0, H])
    d /= np.linalg.norm(d)
    arc = _bezier((r0 - corner, 0.0), (r0, 0.0), np.array([r0, 0.0]) + corner * d, 3)
    return np.vstack([(0.0, 0.0), arc, (R, H)])


# --- hollow vessels -----------------------------------------------------------------------------

def _offset_inward(outer: np.ndarray, wall: float) -> np.ndarray:
    """The polyline ``wall`` inside ``outer`` (mitred), with ``outer`` walked up from the axis."""
    d = np.diff(outer, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n_seg = np.stack([d[:, 1], -d[:, 0]], 1)  # right-hand normal = away from the material's inside
    n = np.vstack([n_seg[:1], n_seg[:-1] + n_seg[1:], n_seg[-1:]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    seg = np.vstack([n_seg[:1], n_seg])  # the miter length is wall / cos(half the turn)
    cos = np.maximum((n * seg).sum(1), 0.3)
    return outer - (wall / cos)[:, None] * n


def _clip_z(poly: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
    """The part of a polyline with non-decreasing z that lies in ``[z_lo, z_hi]``."""
    if np.any(np.diff(poly[:, 1]) < -1e-12):
        raise ValueError("a vessel profile must not go down (walls must not lean inwards)")
    out = []
    for a, b in zip(poly[:-1], poly[1:]):
        for z in (z_lo, z_hi):  # crossings of the clip heights
            if a[1] < z < b[1]:
                out.append(a + (b - a) * (z - a[1]) / (b[1] - a[1]))
        if z_lo <= b[1] <= z_hi:
            out.append(b)
    out = np.array(out)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(out, axis=0), axis=1) > 1e-6])
    return out[keep]


def _vessel(outer: np.ndarray, wall: float, floor: float):
    """Lathe profile of a two-sided vessel wall and its inner surface.

    Args:
        outer: (r, z) outside profile from the axis at z = 0 up to the rim, z non-decreasing.
        wall: wall thickness; floor: height of the inner floor (> wall).

    Returns:
        ``(profile, inner)``: the closed lathe profile (up the outside, over a rounded lip, down the
        inside) and the inner surface from the floor's edge up to the rim, as (r, z) arrays.
    """
    if floor <= wall:
        raise ValueError("the floor must be thicker than the wall")
    R, H = outer[-1]
    inner = _clip_z(_offset_inward(outer, wall), floor, H)
    if abs(inner[-1, 1] - H) > 1e-9:
        raise ValueError("inner wall does not reach the rim")
    lip = ((R + inner[-1, 0]) / 2, H + 0.35 * (R - inner[-1, 0]))
    profile = np.vstack([outer, lip, inner[::-1], (0.0, floor)])
    return profile, inner


def _vessel_colliders(inner: np.ndarray, floor: float, tiers: int = 1, n: int = 12,
                      thickness: float = 0.005, phase: float = 0.0) -> list[Shape]:
    """Invisible boxes around a vessel's cavity: a base slab and ``tiers`` rings of ``n`` wall boxes.

    Each ring approximates one chord of the inner profile; it is pushed outwards by the profile's
    bulge so that no box enters the cavity, and thinned where it would poke below z = 0.
    """
    shapes = []
    a = inner[0, 0] / np.sqrt(2.0)  # two squares rotated 45 degrees: an 8-pointed slab to the floor's edge
    for yaw in (0.0, np.pi / 4):
        shapes.append(_collider((a, a, floor / 2), rot_z(yaw) @ translation(0, 0, floor / 2)))
    # split the inner profile into tiers of similar arc length
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(inner, axis=0), axis=1))])
    cuts = np.interp(np.linspace(0, arc[-1], tiers + 1), arc, np.arange(len(inner)))
    for k in range(tiers):
        lo, hi = cuts[k], cuts[k + 1]
        p0 = np.array([np.interp(lo, np.arange(len(inner)), inner[:, i]) for i in range(2)])
        p1 = np.array([np.interp(hi, np.arange(len(inner)), inner[:, i]) for i in range(2)])
        mid = inner[int(np.ceil(lo)):int(np.floor(hi)) + 1]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        nrm = np.array([d[1], -d[0]]) / L  # outwards, away from the cavity
        shift = max(float(((mid - p0) @ nrm).max(initial=0.0)), 0.0)
        t = thickness
        if nrm[1] < 0:  # slanted wall: the outer lower edge must stay above the table
            t = min(t, p0[1] / -nrm[1] - shift)
        t = max(t, 0.002)
        c = (p0 + p1) / 2 + (shift + t / 2) * nrm
        alpha = np.arctan2(d[0], d[1])  # tilt of the wall from vertical
        w = 2 * (max(p0[0], p1[0]) + shift) * np.tan(np.pi / n) * 1.02
        for j in range(n):
            T = rot_z(phase + 2 * np.pi * j / n) @ translation(c[0], 0, c[1]) @ rot_y(alpha)
            shapes.append(_collider((t / 2, w / 2, L / 2), T))
    return shapes


def _hollow(outer, wall, floor, segments, color, tiers=1, n_walls=12, surface=None):
    """A vessel's visual mesh (not colliding) and its box colliders (as thick as the wall, so that
    they stick out of the visual by at most a few millimetres)."""
    profile, inner = _vessel(np.asarray(outer, float), wall, floor)
    body = _mesh(meshgen.lathe(profile, segments), None, color, collide=False, surface=surface)
    return [body, *_vessel_colliders(inner, floor, tiers, n_walls, thickness=wall)], inner


# --- categories ---------------------------------------------------------------------------------

_STEEL = [(0.55, 0.55, 0.57)]
_CERAMIC = [(0.85, 0.85, 0.82), (0.75, 0.12, 0.08), (0.1, 0.25, 0.6), (0.85, 0.65, 0.1),
            (0.15, 0.45, 0.2), (0.06, 0.06, 0.07), (0.55, 0.75, 0.8)]
_WOOD = [(0.45, 0.27, 0.12), (0.3, 0.17, 0.07)]


# foods ---------------------------------------------------------------------------------------------

def _apple(rng):
    R = _u(rng, 0.036, 0.045)
    hz = R * _u(rng, 0.85, 0.95)
    t = np.linspace(0, np.pi, 11)
    r = R * np.sin(t) * (1 - 0.08 * np.cos(t))  # apples are wider at the top
    z = -hz * np.cos(t) + 0.25 * hz * np.exp(-(t / 0.45) ** 2) - 0.3 * hz * np.exp(-((np.pi - t) / 0.45) ** 2)
    V, F = meshgen.lathe(np.stack([r, z], 1), 16)
    V = meshgen.perturb_radial(V, rng, 0.02, 2.5)
    V[:, 2] -= V[:, 2].min()
    top = float(V[np.abs(V[:, :2]).sum(1) < 1e-9, 2].max())  # the top pole: bottom of the dimple
    color = _color(rng, [(0.5, 0.03, 0.02), (0.3, 0.55, 0.05), (0.75, 0.55, 0.05), (0.6, 0.12, 0.03)])
    lean = _u(rng, -0.004, 0.004)
    stem = meshgen.tube([(0, 0, top - 0.003), (0.3 * lean, 0, top + 0.008), (lean, 0, top + 0.016)], 0.0017, 5)
    shapes = [_mesh((V, F), None, color), _mesh(stem, None, (0.25, 0.14, 0.05, 1.0), collide=False)]
    if rng.random() < 0.5:  # a leaf on half of the apples
        L = _u(rng, 0.022, 0.03)
        a = np.linspace(0, 2 * np.pi, 9)[:-1]
        leaf = np.stack([L / 2 * (1 + np.cos(a)), 0.3 * L * np.sin(a)], 1)
        T = translation(0.3 * lean, 0, top + 0.008) @ rot_z(_u(rng, 0, 2 * np.pi)) @ rot_y(-0.4)
        shapes.append(_polygon_plate(leaf, 0.0, 0.0008, (0.15, 0.4, 0.05, 1.0), collide=False))
        shapes[-1] = dataclasses.replace(shapes[-1], T_body_shape=T @ shapes[-1].T_body_shape)
    return shapes, 800.0


def _tomato(rng):
    R = _u(rng, 0.03, 0.04)
    hz = R * _u(rng, 0.72, 0.85)
    t = np.linspace(0, np.pi, 10)
    V, F = meshgen.lathe(np.stack([R * np.sin(t), -hz * np.cos(t)], 1), 15)
    th = np.arctan2(V[:, 1], V[:, 0])
    V[:, :2] *= (1 + 0.045 * np.cos(5 * th + _u(rng, 0, 2 * np.pi)))[:, None]  # five shallow lobes
    V = meshgen.perturb_radial(V, rng, 0.015, 3.0)
    V[:, 2] -= V[:, 2].min()
    top = float(V[:, 2].max())
    color = _color(rng, [(0.6, 0.04, 0.02), (0.7, 0.12, 0.02), (0.75, 0.3, 0.02)])
    # a five-pointed calyx, bent down to follow the fruit's top
    a = np.pi / 5 * np.arange(10)
    rad = np.where(np.arange(10) % 2 == 0, 0.38 * R, 0.1 * R)
    Vc, Fc = meshgen.extrude(np.stack([rad * np.cos(a), rad * np.sin(a)], 1), 0.0, 0.0012)
    Vc[:, 2] -= hz * (Vc[:, 0] ** 2 + Vc[:, 1] ** 2) / (2 * R * R)
    green = (0.12, 0.35, 0.04, 1.0)
    stem = meshgen.tube([(0, 0, top - 0.001), (0, 0, top + 0.007)], 0.0015, 5)
    return [_mesh((V, F), None, color), _mesh((Vc, Fc), translation(0, 0, top - 0.0004), green, collide=False),
            _mesh(stem, None, green, collide=False)], 950.0


def _potato(rng):
    L, W = _u(rng, 0.08, 0.12), _u(rng, 0.05, 0.07)
    H = _u(rng, 0.045, min(W, 0.06))
    V, F = meshgen.ellipsoid((L / 2, W / 2, H / 2), 8, 14)
    V = meshgen.perturb_radial(V, rng, 0.06, 2.0)
    V = meshgen.perturb_radial(V, rng, 0.02, 6.0)
    V[:, 2] -= V[:, 2].min()
    color = _color(rng, [(0.38, 0.24, 0.1), (0.45, 0.32, 0.14), (0.3, 0.16, 0.08)])
    return [_mesh((V, F), None, color)], 1080.0


def _egg(rng):
    L, W = _u(rng, 0.055, 0.062), _u(rng, 0.042, 0.046)
    t = np.linspace(0, np.pi, 11)
    r = np.sin(t) * (1 + 0.12 * np.cos(t))  # blunt end at the bottom
    V, F = meshgen.lathe(np.stack([W / 2 * r / r.max(), -L / 2 * np.cos(t)], 1), 14)
    V = np.stack([V[:, 2], V[:, 1], -V[:, 0]], 1)  # lie it on its side (a rotation z -> x)
    V[:, 2] -= V[:, 2].min()
    color = _color(rng, [(0.85, 0.82, 0.75), (0.6, 0.38, 0.2), (0.7, 0.5, 0.32)], 0.02)
    return [_mesh((V, F), None, color)], 1030.0


def _bread(rng):
    L, W, H = _u(rng, 0.25, 0.32), _u(rng, 0.11, 0.13), _u(rng, 0.10, 0.14)
    V, F = meshgen.superellipsoid((L / 2, W / 2, 0.7 * H), 0.6, 0.45, 10, 16)
    V = meshgen.perturb_radial(V, rng, 0.015, 3.0)
    V[:, 2] = np.maximum(V[:, 2] + 0.3 * H, 0.0)  # a loaf is flat where it was baked on the tray
    color = _color(rng, [(0.5, 0.25, 0.07), (0.6, 0.35, 0.12), (0.35, 0.16, 0.05)])
    return [_mesh((V, F), None, color)], 130.0


def _lettuce(rng):
    R = _u(rng, 0.065, 0.085)
    V, F = meshgen.ellipsoid((R, R, R * _u(rng, 0.8, 0.95)), 9, 16)
    V = meshgen.perturb_radial(V, rng, 0.08, 4.0)
    V = meshgen.perturb_radial(V, rng, 0.03, 8.0)
    V[:, 2] -= V[:, 2].min()
    color = _color(rng, [(0.2, 0.45, 0.06), (0.35, 0.6, 0.15), (0.45, 0.7, 0.25)])
    return [_mesh((V, F), None, color)], 350.0


# vessels -------------------------------------------------------------------------------------------

def _bowl(rng):
    R = _u(rng, 0.06, 0.10)
    H, rb = R * _u(rng, 0.42, 0.6), R * _u(rng, 0.4, 0.55)
    outer = np.vstack([(0.0, 0.0), _bezier((rb, 0.0), (R * _u(rng, 0.92, 1.0), 0.12 * H), (R, H), 5)])
    shapes, _ = _hollow(outer, _u(rng, 0.0035, 0.005), 0.007, 20, _color(rng, _CERAMIC), tiers=3,
                        surface="inside")
    return shapes, 2000.0


def _plate(rng):
    R = _u(rng, 0.10, 0.135)
    H, rf = _u(rng, 0.016, 0.024), R * _u(rng, 0.5, 0.6)
    outer = np.vstack([(0.0, 0.0), _bezier((rf, 0.0), (rf + 0.7 * (R - rf), 0.15 * H), (R, H), 5)])
    shapes, _ = _hollow(outer, 0.004, 0.0065, 24, _color(rng, _CERAMIC), surface="top")
    return shapes, 2000.0


def _cup(rng):
    R, H = _u(rng, 0.032, 0.042), _u(rng, 0.08, 0.12)
    outer = _corner_wall(R * _u(rng, 0.75, 0.85), R, H, 0.004)
    palette = [(0.75, 0.8, 0.85), (0.85, 0.85, 0.82), (0.6, 0.15, 0.1), (0.2, 0.4, 0.65), (0.9, 0.8, 0.3)]
    shapes, _ = _hollow(outer, 0.003, 0.006, 20, _color(rng, palette))
    return shapes, 2000.0


def _mug(rng):
    R, H = _u(rng, 0.038, 0.045), _u(rng, 0.085, 0.10)
    r0 = R * _u(rng, 0.9, 1.0)
    outer = _corner_wall(r0, R, H, 0.005)
    color = _color(rng, _CERAMIC)
    shapes, _ = _hollow(outer, 0.0045, 0.008, 20, color)
    zc, hz, reach = 0.52 * H, 0.28 * H, _u(rng, 0.025, 0.032)
    x0 = np.interp(zc, outer[1:, 1], outer[1:, 0]) - 0.003  # slightly buried in the wall
    path = meshgen.arc_path((x0, 0, zc), hz, reach, (0, 0, 1), (1, 0, 0), 0.0, np.pi, 7)
    shapes.append(_mesh(meshgen.tube(path, _u(rng, 0.005, 0.006), 6), None, color))
    return shapes, 2000.0


def _pan(rng):
    R, H = _u(rng, 0.10, 0.14), _u(rng, 0.04, 0.06)
    outer = _corner_wall(R - _u(rng, 0.012, 0.025), R, H, 0.012)
    body = _color(rng, [(0.05, 0.05, 0.05), (0.55, 0.55, 0.57), (0.15, 0.12, 0.1)])
    shapes, _ = _hollow(outer, 0.004, 0.007, 24, body, surface="inside")
    beta, Lh, rh = _u(rng, 0.12, 0.3), _u(rng, 0.15, 0.2), 0.011
    z0 = H - 0.016
    p0 = np.array([np.interp(z0, outer[1:, 1], outer[1:, 0]) - 0.001, 0.0, z0])
    d = np.array([np.cos(beta), 0.0, np.sin(beta)])
    handle = meshgen.tube([p0, p0 + Lh * d], rh, 8)
    shapes.append(_mesh(handle, None, _color(rng, [(0.04, 0.04, 0.04), *_WOOD]), collide=False))
    shapes.append(_collider((Lh / 2, rh, rh), translation(*(p0 + Lh / 2 * d)) @ rot_y(-beta)))
    return shapes, 2700.0


def _pot(rng):
    R, H = _u(rng, 0.09, 0.12), _u(rng, 0.11, 0.16)
    outer = _corner_wall(R, R, H, 0.012)
    color = _color(rng, [(0.55, 0.55, 0.57), (0.6, 0.1, 0.06), (0.06, 0.06, 0.07), (0.1, 0.2, 0.45)])
    shapes, _ = _hollow(outer, 0.004, 0.007, 20, color, surface="inside")
    zh, w, rt = H - 0.022, _u(rng, 0.025, 0.032), 0.0055
    for side in (1.0, -1.0):  # two loop handles
        path = meshgen.arc_path((side * (R - 0.003), 0, zh), w, w, (0, 1, 0), (side, 0, 0), 0.0, np.pi, 7)
        shapes.append(_mesh(meshgen.tube(path, rt, 6), None, color))
    return shapes, 2700.0


def _kettle(rng):
    rb, hb = _u(rng, 0.055, 0.07), _u(rng, 0.11, 0.15)
    rm, rk = rb * _u(rng, 1.05, 1.2), _u(rng, 0.012, 0.016)
    rt = rm * _u(rng, 0.55, 0.7)
    profile = [(0, 0), (rb - 0.006, 0), (rb, 0.006), (rm, 0.35 * hb), (0.94 * rm, 0.7 * hb), (rt, 0.92 * hb),
               (0.9 * rt, hb), (rk, hb + 0.008), (rk, hb + 0.022), (0, hb + 0.026)]
    color = _color(rng, [(0.6, 0.6, 0.62), (0.65, 0.08, 0.05), (0.06, 0.06, 0.07), (0.85, 0.82, 0.72)])
    black = (0.03, 0.03, 0.03, 1.0)
    spout = [(0.85 * rm, 0, 0.35 * hb), (rm + 0.02, 0, 0.5 * hb), (rm + 0.045, 0, 0.75 * hb),
             (rm + 0.06, 0, 0.85 * hb)]
    zh, reach = 0.93 * hb, _u(rng, 0.05, 0.07)
    handle = meshgen.arc_path((0, 0, zh), 0.88 * rt, reach, (1, 0, 0), (0, 0, 1), 0.0, np.pi, 7)
    return [_mesh(meshgen.lathe(profile, 18), None, color),
            _mesh(meshgen.tube(spout, [0.013, 0.01, 0.008, 0.0065], 6), None, color),
            _mesh(meshgen.tube(handle, 0.009, 6), None, black)], 400.0


# containers and bottles ----------------------------------------------------------------------------

def _shaker(rng, dark: bool):
    r, H, cap_h = _u(rng, 0.016, 0.022), _u(rng, 0.07, 0.10), _u(rng, 0.015, 0.022)
    zc0 = H - cap_h
    hb = zc0 + 0.004  # the body's top hides inside the cap
    rc = 0.85 * r + 0.0012
    body = [(0, 0), (r - 0.003, 0), (r, 0.003), (r, 0.5 * hb), (0.88 * r, 0.8 * hb), (0.85 * r, hb), (0, hb)]
    cap = [(0, zc0), (rc, zc0), (rc, H - 0.35 * cap_h), (0.6 * rc, H - 0.05 * cap_h), (0, H)]
    if dark:
        bc = _color(rng, [(0.06, 0.05, 0.05), (0.3, 0.17, 0.08)])
    else:
        bc = _color(rng, [(0.85, 0.87, 0.87)], 0.01)
    cc = _color(rng, [*_STEEL, (0.05, 0.05, 0.05), (0.8, 0.8, 0.8)], 0.02)
    return [_mesh(meshgen.lathe(body, 16), None, bc), _mesh(meshgen.lathe(cap, 16), None, cc)], 900.0


def _soap_bottle(rng):
    r, hb = _u(rng, 0.026, 0.035), _u(rng, 0.09, 0.13)
    rn, neck = _u(rng, 0.008, 0.011), _u(rng, 0.012, 0.02)
    profile = [(0, 0), (r - 0.004, 0), (r, 0.004), (r, 0.75 * hb), (0.75 * r, 0.93 * hb), (rn, hb),
               (rn, hb + neck), (0, hb + neck)]
    V, F = meshgen.lathe(profile, 16)
    V[:, 1] *= _u(rng, 0.55, 1.0)  # many soap bottles are oval
    color = _color(rng, [(0.8, 0.3, 0.45), (0.3, 0.65, 0.3), (0.2, 0.45, 0.8), (0.9, 0.75, 0.2),
                         (0.85, 0.85, 0.85)])
    pump = _color(rng, [(0.9, 0.9, 0.9), (0.05, 0.05, 0.05)], 0.01)
    zt = hb + neck
    return [_mesh((V, F), None, color),
            box((0.011, 0.011, 0.007), translation(0, 0, zt + 0.007), pump),
            box((0.012, 0.004, 0.004), translation(0.02, 0, zt + 0.010), pump)], 900.0


def _wine_bottle(rng):
    r, H = _u(rng, 0.036, 0.04), _u(rng, 0.29, 0.32)
    hb, rn = H * _u(rng, 0.58, 0.64), _u(rng, 0.0125, 0.0145)
    profile = [(0, 0.01), (r - 0.006, 0), (r, 0.005), (r, hb), (0.82 * r, hb + 0.035), (1.25 * rn, 0.76 * H),
               (rn, 0.8 * H), (rn, H - 0.012), (rn + 0.0022, H - 0.01), (rn + 0.0022, H), (0, H)]
    glass = _color(rng, [(0.02, 0.12, 0.03), (0.06, 0.02, 0.02), (0.25, 0.18, 0.05)], 0.01)
    label = _color(rng, [(0.85, 0.8, 0.65), (0.9, 0.9, 0.88), (0.1, 0.1, 0.1)], 0.02)
    foil = _color(rng, [(0.5, 0.05, 0.05), (0.7, 0.55, 0.15), (0.05, 0.05, 0.05)], 0.02)
    z1 = hb * _u(rng, 0.2, 0.35)
    z2 = z1 + _u(rng, 0.07, 0.1)
    rf = rn + 0.0028
    return [_mesh(meshgen.lathe(profile, 16), None, glass),
            _mesh(meshgen.lathe([(r + 0.0006, z1), (r + 0.0006, z2)], 16), None, label, collide=False),
            _mesh(meshgen.lathe([(rf, H - 0.05), (rf, H + 0.0006), (0, H + 0.0006)], 16), None, foil,
                  collide=False)], 1000.0


def _box(rng):
    w, d, h = _u(rng, 0.2, 0.35), _u(rng, 0.2, 0.35), _u(rng, 0.15, 0.3)
    card = _color(rng, [(0.45, 0.3, 0.15), (0.55, 0.4, 0.22)])
    tape = _color(rng, [(0.65, 0.5, 0.3), (0.8, 0.8, 0.78)], 0.02)
    return [box((w / 2, d / 2, h / 2), translation(0, 0, h / 2), card),
            box((w / 2 + 0.0008, 0.024, 0.03), translation(0, 0, h - 0.03 + 0.0008), tape, collide=False)], 30.0


def _book(rng):
    L = _u(rng, 0.15, 0.25)
    W, T = _u(rng, 0.11, min(0.18, 0.8 * L)), _u(rng, 0.02, 0.05)
    c = 0.0025  # cover board thickness
    cover = _color(rng, [(0.5, 0.05, 0.05), (0.05, 0.15, 0.4), (0.1, 0.3, 0.1), (0.6, 0.5, 0.1),
                         (0.1, 0.1, 0.1), (0.8, 0.8, 0.75)])
    pages = (0.85, 0.82, 0.7, 1.0)
    y0, y1 = -W / 2 + c, W / 2 - 0.003  # pages are set back from the open edges
    kw = dict(collide=False)
    return [box((L / 2, W / 2, c / 2), translation(0, 0, c / 2), cover, **kw),
            box((L / 2, W / 2, c / 2), translation(0, 0, T - c / 2), cover, **kw),
            box((L / 2, c / 2, T / 2 - c), translation(0, -W / 2 + c / 2, T / 2), cover, **kw),
            box((L / 2 - 0.003, (y1 - y0) / 2, T / 2 - c), translation(0, (y0 + y1) / 2, T / 2), pages, **kw),
            _collider((L / 2, W / 2, T / 2), translation(0, 0, T / 2))], 600.0


def _credit_card(rng):
    t = _UTENSIL_T  # a real card is 0.76 mm thick; 8 mm keeps its contacts stable
    color = _color(rng, [(0.05, 0.2, 0.55), (0.6, 0.6, 0.62), (0.05, 0.05, 0.05), (0.6, 0.1, 0.1),
                         (0.15, 0.45, 0.2)])
    return [box((0.0428, 0.027, t / 2), translation(0, 0, t / 2), color),
            box((0.006, 0.0045, 0.00015), translation(-0.025, 0.005, t + 0.00015), (0.8, 0.6, 0.2, 1.0),
                collide=False)], 300.0


def _dish_sponge(rng):
    L, W, H = _u(rng, 0.09, 0.11), _u(rng, 0.06, 0.075), _u(rng, 0.025, 0.04)
    foam = _color(rng, [(0.9, 0.75, 0.1), (0.9, 0.4, 0.4), (0.3, 0.6, 0.85)])
    scrub = _color(rng, [(0.1, 0.4, 0.12), (0.15, 0.15, 0.5)])
    return [box((L / 2, W / 2, 0.35 * H), translation(0, 0, 0.35 * H), foam),
            box((L / 2, W / 2, 0.15 * H), translation(0, 0, 0.85 * H), scrub)], 100.0


# utensils: x along the length, lying flat; thin visual parts sit inside colliders from z = 0 ----------

def _knife(rng):
    Lh, wh, th = _u(rng, 0.09, 0.12), _u(rng, 0.018, 0.022), _u(rng, 0.016, 0.02)
    Lb, wb, tb = _u(rng, 0.12, 0.18), _u(rng, 0.025, 0.04), 0.0025
    zc = th / 2
    blade = [(0, -wb / 2), (0.65 * Lb, -wb / 2), (Lb, wb / 2 - 0.004), (Lb - 0.004, wb / 2), (0, wb / 2)]
    handle = _color(rng, [(0.04, 0.04, 0.04), *_WOOD, (0.6, 0.1, 0.08)])
    return [box((Lh / 2, wh / 2, th / 2), translation(-Lh / 2, 0, th / 2), handle),
            _polygon_plate(blade, zc - tb / 2, zc + tb / 2, (0.7, 0.7, 0.72, 1.0), collide=False),
            _slab_collider((0, -wb / 2, 0), (Lb, wb / 2, max(_UTENSIL_T, zc + tb / 2)))], 1500.0


def _butter_knife(rng):
    Lh, Lb, w = _u(rng, 0.085, 0.1), _u(rng, 0.09, 0.11), _u(rng, 0.018, 0.02)
    t = _UTENSIL_T
    blade = [(0, -w / 2), (Lb - 0.008, -w / 2), (Lb - 0.002, -w / 2 + 0.004), (Lb, 0), (Lb - 0.002, w / 2 - 0.004),
             (Lb - 0.008, w / 2), (0, w / 2)]
    steel = _color(rng, _STEEL, 0.02)
    return [box((Lh / 2, 0.0065, t / 2), translation(-Lh / 2, 0, t / 2), steel),
            _polygon_plate(blade, t / 2 - 0.00125, t / 2 + 0.00125, steel, collide=False),
            _slab_collider((0, -w / 2, 0), (Lb, w / 2, t))], 1500.0


def _handle_prism(Lh, w0, w1, z0, z1, color, **kw) -> Shape:
    """A tapered flat handle from x = -Lh (width w1) to x = 0 (width w0)."""
    return _polygon_plate([(-Lh, -w1 / 2), (0, -w0 / 2), (0, w0 / 2), (-Lh, w1 / 2)], z0, z1, color, **kw)


def _fork(rng):
    Lh, wH, Lt = _u(rng, 0.11, 0.13), _u(rng, 0.022, 0.026), _u(rng, 0.028, 0.034)
    t, tt, Ln = _UTENSIL_T, 0.0025, 0.022
    steel = _color(rng, _STEEL, 0.02)
    z0, z1 = t / 2 - tt / 2, t / 2 + tt / 2
    shapes = [_handle_prism(Lh, 0.008, 0.016, t / 2 - 0.002, t / 2 + 0.002, steel, collide=False),
              _polygon_plate([(0, -0.004), (Ln, -wH / 2), (Ln, wH / 2), (0, 0.004)], z0, z1, steel, collide=False)]
    wt = 0.0028
    for i in range(4):
        y = -wH / 2 + wt / 2 + i * (wH - wt) / 3
        shapes.append(box((Lt / 2, wt / 2, tt / 2), translation(Ln + Lt / 2, y, t / 2), steel, collide=False))
    shapes += [_slab_collider((-Lh, -0.008, 0), (0, 0.008, t)), _slab_collider((0, -wH / 2, 0), (Ln + Lt, wH / 2, t))]
    return shapes, 1500.0


def _spoon(rng):
    Lh, R = _u(rng, 0.12, 0.14), _u(rng, 0.017, 0.021)
    t, sx = _UTENSIL_T, 1.35
    depth = 0.0065
    outer = np.vstack([(0.0, 0.0), _bezier((0.5 * R, 0.0), (R, 0.1 * depth), (R, depth), 4)])
    profile, _ = _vessel(outer, 0.0015, 0.0025)
    V, F = meshgen.lathe(profile, 12)
    V[:, 0] *= sx  # an oval bowl
    steel = _color(rng, [*_STEEL, (0.05, 0.05, 0.05), (0.7, 0.1, 0.08)], 0.02)
    return [_handle_prism(Lh, 0.008, 0.014, t / 2 - 0.002, t / 2 + 0.002, steel, collide=False),
            _mesh((V, F), translation(sx * R - 0.002, 0, 0), steel, collide=False),
            _slab_collider((-Lh, -0.007, 0), (0, 0.007, t)),
            _slab_collider((-0.002, -R, 0), (2 * sx * R - 0.002, R, t))], 1500.0


def _spatula(rng):
    Lh, wh, th = _u(rng, 0.12, 0.15), _u(rng, 0.02, 0.024), _u(rng, 0.014, 0.018)
    Lb, wb, tb = _u(rng, 0.08, 0.1), _u(rng, 0.06, 0.08), 0.003
    zc = th / 2
    blade = [(0, -0.01), (0.025, -wb / 2), (Lb - 0.01, -wb / 2), (Lb, -wb / 2 + 0.01), (Lb, wb / 2 - 0.01),
             (Lb - 0.01, wb / 2), (0.025, wb / 2), (0, 0.01)]
    handle = _color(rng, [(0.04, 0.04, 0.04), *_WOOD])
    head = _color(rng, [(0.04, 0.04, 0.04), *_STEEL, (0.7, 0.1, 0.08)], 0.02)
    return [box((Lh / 2, wh / 2, th / 2), translation(-Lh / 2, 0, th / 2), handle),
            _polygon_plate(blade, zc - tb / 2, zc + tb / 2, head, collide=False),
            _slab_collider((0, -wb / 2, 0), (Lb, wb / 2, max(_UTENSIL_T, zc + tb / 2)))], 600.0


def _ladle(rng):
    R = _u(rng, 0.035, 0.045)
    H = R * _u(rng, 0.75, 0.9)
    outer = np.vstack([(0.0, 0.0), _bezier((0.45 * R, 0.0), (R, 0.05 * H), (R, H), 5)])
    profile, _ = _vessel(outer, 0.002, 0.0035)
    steel = _color(rng, [*_STEEL, (0.05, 0.05, 0.05)], 0.02)
    beta, Lh = _u(rng, 0.3, 0.45), _u(rng, 0.2, 0.25)
    p0 = np.array([R - 0.004, 0.0, H - 0.003])
    c = p0 + Lh / 2 * np.array([np.cos(beta), 0.0, np.sin(beta)])
    T = translation(*c) @ rot_y(-beta)
    shapes = [_mesh(meshgen.lathe(profile, 14), None, steel),  # not a receptacle: its hull collides
              box((Lh / 2, 0.007, 0.0025), T, steel, collide=False),
              _collider((Lh / 2, 0.007, 0.004), T)]
    # tip it over until the handle's end touches the table too: the pose it comes to rest in
    V, _ = geometry.body_mesh(shapes, visual_only=False)
    far = V[:, 0] > 2 * R
    for gamma in np.arange(0.0, beta + 0.3, 0.005):
        z = geometry.transform_points(rot_y(gamma), V)[:, 2]
        if z[far].min() <= z[~far].min():
            break
    return [_transformed(s, rot_y(gamma)) for s in shapes], 800.0


_BUILDERS = {
    "Apple": _apple, "Book": _book, "Bowl": _bowl, "Box": _box, "Bread": _bread, "ButterKnife": _butter_knife,
    "CreditCard": _credit_card, "Cup": _cup, "DishSponge": _dish_sponge, "Egg": _egg, "Fork": _fork,
    "Kettle": _kettle, "Knife": _knife, "Ladle": _ladle, "Lettuce": _lettuce, "Mug": _mug, "Pan": _pan,
    "PepperShaker": lambda rng: _shaker(rng, dark=True), "Plate": _plate, "Pot": _pot, "Potato": _potato,
    "SaltShaker": lambda rng: _shaker(rng, dark=False), "SoapBottle": _soap_bottle, "Spatula": _spatula,
    "Spoon": _spoon, "Tomato": _tomato, "WineBottle": _wine_bottle,
}
assert set(_BUILDERS) == set(CATEGORIES) == set(SIZE_CLASS) == set(SIZE_RANGES)


# --- public API ---------------------------------------------------------------------------------

def _transformed(s: Shape, T: np.ndarray) -> Shape:
    return dataclasses.replace(s, T_body_shape=T @ s.T_body_shape)


def _scaled(s: Shape, k: float) -> Shape:
    T = s.T_body_shape.copy()
    T[:3, 3] *= k
    return dataclasses.replace(
        s, T_body_shape=T, half_size=tuple(k * h for h in s.half_size), radius=k * s.radius,
        half_length=k * s.half_length, vertices=None if s.vertices is None else (s.vertices * k).astype(np.float32))


def make_object(category: str, rng: np.random.Generator, scale: float | None = None) -> ObjectModel:
    """Generate one object of ``category`` with size and colours drawn from ``rng``.

    Args:
        category: one of :data:`CATEGORIES`.
        rng: the random source; the same generator state gives the same object.
        scale: optional uniform factor applied on top of the drawn size (``None``: natural size, within
            :data:`SIZE_RANGES`).

    Returns:
        The model, re-centred so that its bounding box's base centre is the origin.

    Raises:
        ValueError: for an unknown category (the message lists the valid ones).
    """
    if category not in _BUILDERS:
        raise ValueError(f"unknown object category {category!r}; valid categories: {', '.join(CATEGORIES)}")
    shapes, density = _BUILDERS[category](rng)
    if scale is not None:
        if not scale > 0:
            raise ValueError(f"scale must be > 0, got {scale}")
        shapes = [_scaled(s, float(scale)) for s in shapes]
    V, _ = geometry.body_mesh(shapes, visual_only=False)
    lo, hi = V.min(0), V.max(0)
    T = translation(-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2])
    shapes = [_transformed(s, T) for s in shapes]
    V = geometry.transform_points(T, V)
    return ObjectModel(category, shapes, height=float(V[:, 2].max()),
                       footprint_radius=float(np.linalg.norm(V[:, :2], axis=1).max()),
                       pickupable=True, receptacle=category in RECEPTACLES, density=density)


def surface_point(model: ObjectModel) -> np.ndarray:
    """Where an object is put on/in a receptacle: the top of its surface shape on its axis (body frame).

    For a vessel that is the inner floor, for a plate the top of its well. Hollow non-receptacles
    (Mug, Cup) use their vessel mesh.

    Raises:
        ValueError: if the model has no surface shape and is not hollow.
    """
    shapes = [s for s in model.shapes if s.surface is not None]
    if not shapes and model.category in HOLLOW:
        shapes = [s for s in model.shapes if s.kind == "mesh" and s.visual and not s.collide][:1]
    for s in shapes:
        V, F = geometry.shape_mesh(s)
        x, y = s.T_body_shape[:2, 3] + 1e-4  # just off the axis, where the lathe's fan vertices are
        t, _ = geometry.ray_mesh((x, y, model.height + 1.0), (0, 0, -1), V, F)
        if len(t):
            return np.array([x, y, model.height + 1.0 - t[0]])
    raise ValueError(f"{model.category} has no surface shape")
