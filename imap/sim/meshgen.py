"""Procedural triangle meshes for the object catalog (numpy only).

Every generator returns ``(vertices, triangles)``: ``(V, 3) float32`` and ``(F, 3) uint32``, with
triangles counter-clockwise seen from outside (outward normals). Closed generators (``lathe`` of a
profile that starts and ends on the axis, ``ellipsoid``, ``tube`` with caps, ``extrude``, ``box_mesh``,
``cylinder_mesh``) give watertight surfaces, so their signed volume is positive.

Most generators are built on one idea: a stack of *rows*, each either a ring of ``S`` vertices or a
single pole vertex, stitched row to row. A lathe, a UV-sphere, a capped tube and a prism are all
such stacks; poles close the ends with triangle fans, so no degenerate slivers appear on the axis.

The renderer (CPU lavapipe) is slow per triangle, so the catalog keeps objects under ~600 triangles.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]

_EPS = 1e-9


def _finish(V, F) -> Mesh:
    return np.ascontiguousarray(V, dtype=np.float32), np.ascontiguousarray(F, dtype=np.uint32)


def _stitch(rows: Sequence[np.ndarray]) -> Mesh:
    """Stitch consecutive rows (rings of equal size or single-vertex poles) into triangles.

    Orientation: with ``i`` the row index and ``j`` the index within a ring, the faces' normals point
    along ``d/dj x d/di``. For a lathe (rings counter-clockwise about z, rows from the bottom up
    the outside) that is outward.
    """
    rows = [np.atleast_2d(np.asarray(r, dtype=np.float64)) for r in rows]
    sizes = {len(r) for r in rows if len(r) > 1}
    if len(sizes) > 1:
        raise ValueError(f"all rings must have the same size, got {sorted(sizes)}")
    S = sizes.pop() if sizes else 0
    if S < 3:
        raise ValueError("need at least one ring of 3 or more vertices")
    starts = np.cumsum([0] + [len(r) for r in rows])
    j = np.arange(S)
    jn = (j + 1) % S
    tris = []
    for i in range(len(rows) - 1):
        a0, a1 = starts[i], starts[i + 1]
        pole0, pole1 = len(rows[i]) == 1, len(rows[i + 1]) == 1
        if pole0 and pole1:
            raise ValueError(f"rows {i} and {i + 1} are both poles (nothing to stitch)")
        if pole0:  # fan from a pole up to a ring
            tris.append(np.stack([np.full(S, a0), a1 + jn, a1 + j], 1))
        elif pole1:  # fan from a ring up to a pole
            tris.append(np.stack([a0 + j, a0 + jn, np.full(S, a1)], 1))
        else:  # quad strip, two triangles per quad
            tris.append(np.stack([a0 + j, a0 + jn, a1 + jn], 1))
            tris.append(np.stack([a0 + j, a1 + jn, a1 + j], 1))
    return _finish(np.concatenate(rows), np.concatenate(tris))


def lathe(profile_rz, segments: int = 24, phase: float = 0.0) -> Mesh:
    """Surface of revolution about z of a polyline of ``(r, z)`` points.

    The outward side is to the right when walking along the profile in the (r, z) half-plane
    (i.e. walk from the bottom centre outwards, up the outside, ...). Points with ``r == 0`` become
    single pole vertices closed by fans. A hollow vessel is a profile that goes up the outside,
    over the rim and back down the inside to the axis: ``[(0, 0), (R, 0), (R, H), (R - t, H),
    (R - t, b), (0, b)]`` is a cup with wall ``t`` and floor ``b``.

    Args:
        profile_rz: (P, 2) points, ``r >= 0``; consecutive points must differ.
        segments: vertices per ring (>= 3).
        phase: angle of the first ring vertex (radians).

    Returns:
        ``(vertices, triangles)``; ``2 * segments * (P - 1)`` triangles minus ``segments`` per pole.
    """
    P = np.asarray(profile_rz, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
        raise ValueError("profile_rz must be (P >= 2, 2) points (r, z)")
    if np.any(P[:, 0] < -_EPS):
        raise ValueError("profile radii must be >= 0")
    if np.any(np.linalg.norm(np.diff(P, axis=0), axis=1) < _EPS):
        raise ValueError("consecutive profile points must differ")
    if segments < 3:
        raise ValueError("segments must be >= 3")
    th = phase + 2 * np.pi * np.arange(segments) / segments
    c, s = np.cos(th), np.sin(th)
    rows = []
    for r, z in P:
        if r <= _EPS:
            rows.append(np.array([[0.0, 0.0, z]]))
        else:
            rows.append(np.stack([r * c, r * s, np.full(segments, z)], 1))
    return _stitch(rows)


def ellipsoid(radii, rings: int = 10, segments: int = 16) -> Mesh:
    """A UV ellipsoid centred at the origin with semi-axes ``radii`` (x, y, z).

    ``rings`` latitude bands; ``2 * segments * (rings - 1)`` triangles.
    """
    t = np.linspace(0.0, np.pi, rings + 1)
    V, F = lathe(np.stack([np.sin(t), -np.cos(t)], 1), segments)
    V[np.abs(V) < 1e-7] = 0.0  # sin(pi) is not exactly 0
    return _finish(V * np.asarray(radii, dtype=np.float32), F)


def sphere_mesh(radius: float, rings: int = 12, segments: int = 24) -> Mesh:
    """A UV sphere of ``radius`` centred at the origin (vertices lie on the sphere)."""
    return ellipsoid((radius, radius, radius), rings, segments)


def superellipsoid(radii, e_vertical: float, e_horizontal: float, rings: int = 10,
                   segments: int = 16) -> Mesh:
    """A superellipsoid (rounded box / loaf shape) centred at the origin.

    Args:
        radii: semi-axes (x, y, z).
        e_vertical: squareness in the vertical direction (1 = round, -> 0 = boxy).
        e_horizontal: squareness in the horizontal cross-section.
    """
    V, F = ellipsoid((1.0, 1.0, 1.0), rings, segments)
    V = V.astype(np.float64)
    phi = np.arcsin(np.clip(V[:, 2], -1, 1))
    th = np.arctan2(V[:, 1], V[:, 0])

    def f(w, e, fn):
        v = fn(w)
        return np.sign(v) * np.abs(v) ** e

    cphi = f(phi, e_vertical, np.cos)
    out = np.stack([cphi * f(th, e_horizontal, np.cos), cphi * f(th, e_horizontal, np.sin),
                    f(phi, e_vertical, np.sin)], 1)
    return _finish(out * np.asarray(radii, dtype=np.float64), F)


def perturb_radial(vertices, rng: np.random.Generator, amplitude: float, frequency: float = 3.0,
                   waves: int = 6, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Seeded smooth bumps: scale each vertex's distance to ``center`` by ``1 + noise``.

    The noise is a sum of ``waves`` plane waves over the direction from the centre, so it is smooth
    and identical for coincident vertices (no cracks). ``amplitude`` is the relative bump size.
    """
    V = np.asarray(vertices, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    d = V - c
    n = np.linalg.norm(d, axis=1, keepdims=True)
    u = d / np.maximum(n, 1e-12)
    w = rng.normal(size=(waves, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    ph = rng.uniform(0, 2 * np.pi, waves)
    noise = np.sin(frequency * (u @ w.T) + ph).sum(1) / np.sqrt(waves)
    return (c + d * (1.0 + amplitude * noise)[:, None]).astype(np.float32)


def tube(path, radius, segments: int = 8, caps: bool = True) -> Mesh:
    """A tube of circular cross-section swept along a polyline (handles, stems, spouts).

    Args:
        path: (K >= 2, 3) centre-line points.
        radius: scalar or (K,) radii (a taper, e.g. a spout).
        segments: vertices per cross-section.
        caps: close both ends with fans (a closed solid).

    Returns:
        ``(vertices, triangles)``; ``2 * segments * K`` triangles with caps.
    """
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError("path must be (K >= 2, 3)")
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(p),))
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.concatenate([d[:1], d[:-1] + d[1:], d[-1:]])  # vertex tangents (averaged at joints)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    # parallel transport of a normal keeps the cross-sections from twisting
    helper = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(helper, t[0])
    n /= np.linalg.norm(n)
    v = 2 * np.pi * np.arange(segments) / segments
    rows = [p[:1]] if caps else []
    for k in range(len(p)):
        n = n - t[k] * (n @ t[k])
        n /= np.linalg.norm(n)
        b = np.cross(t[k], n)  # (n, b, t) right-handed, so d/dv x d/du points outward
        rows.append(p[k] + r[k] * (np.cos(v)[:, None] * n + np.sin(v)[:, None] * b))
    if caps:
        rows.append(p[-1:])
    return _stitch(rows)


def arc_path(center, radius_a: float, radius_b: float, axis_a, axis_b, start: float, stop: float,
             n: int) -> np.ndarray:
    """``n`` points ``center + ra cos(s) axis_a + rb sin(s) axis_b`` for s in [start, stop] (handles)."""
    s = np.linspace(start, stop, n)[:, None]
    return (np.asarray(center, float) + radius_a * np.cos(s) * np.asarray(axis_a, float)
            + radius_b * np.sin(s) * np.asarray(axis_b, float))


def extrude(polygon_xy, z0: float, z1: float) -> Mesh:
    """A prism from a polygon in the xy-plane, between heights ``z0 < z1``.

    The polygon must be counter-clockwise and star-shaped about the origin (each cap is a fan
    from the origin): convex blades, leaves and stars all qualify.
    """
    poly = np.asarray(polygon_xy, dtype=np.float64)
    if z1 <= z0:
        raise ValueError("extrude needs z0 < z1")
    x, y = poly[:, 0], poly[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) <= 0:
        raise ValueError("polygon must be counter-clockwise")
    lo = np.column_stack([poly, np.full(len(poly), z0)])
    hi = np.column_stack([poly, np.full(len(poly), z1)])
    return _stitch([np.array([[0.0, 0.0, z0]]), lo, hi, np.array([[0.0, 0.0, z1]])])


def box_mesh(half_size) -> Mesh:
    """An axis-aligned box centred at the origin: 24 vertices (flat-shaded faces), 12 triangles."""
    h = np.asarray(half_size, dtype=np.float64)
    V, F = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u, w = [a for a in range(3) if a != axis]
            quad = []
            for du, dw in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign * h[axis]
                p[u], p[w] = du * h[u], dw * h[w]
                quad.append(p)
            n = np.cross(quad[1] - quad[0], quad[2] - quad[0])
            if n[axis] * sign < 0:  # reverse the quad where its winding would point inward
                quad = quad[::-1]
            o = len(V)
            V += quad
            F += [[o, o + 1, o + 2], [o, o + 2, o + 3]]
    return _finish(np.array(V), np.array(F))


def cylinder_mesh(radius: float, half_length: float, segments: int = 24) -> Mesh:
    """A capped cylinder along the **x** axis (SAPIEN's convention), centred at the origin."""
    V, F = lathe([(0, -half_length), (radius, -half_length), (radius, half_length), (0, half_length)],
                 segments)
    # rotate z -> x with (x, y, z) -> (z, y, -x): a proper rotation, so the winding stays outward
    return _finish(np.stack([V[:, 2], V[:, 1], -V[:, 0]], 1), F)


def split_creases(vertices, triangles, angle_deg: float = 50.0) -> Mesh:
    """Duplicate vertices along sharp edges so that per-vertex normals shade them crisply.

    A renderer that averages face normals per vertex (as ``imap.sim.builder`` does) rounds off
    every corner of a welded mesh; after this, faces that meet at more than ``angle_deg`` no longer
    share vertices. Geometry and triangle count are unchanged.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(triangles, dtype=np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fu = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    cos_lim = np.cos(np.deg2rad(angle_deg))
    corner_face = np.repeat(np.arange(len(F)), 3)
    corner_vert = F.ravel()
    order = np.argsort(corner_vert, kind="stable")
    bounds = np.searchsorted(corner_vert[order], np.arange(len(V) + 1))
    new_index = np.empty(len(corner_vert), dtype=np.int64)
    out_v = []
    for v in range(len(V)):
        corners = order[bounds[v]:bounds[v + 1]]
        if len(corners) == 0:
            continue
        faces = corner_face[corners]
        # smoothing groups: connected components of "normals within the crease angle"
        similar = (fu[faces] @ fu[faces].T) > cos_lim
        group = -np.ones(len(faces), dtype=np.int64)
        for k in range(len(faces)):
            if group[k] >= 0:
                continue
            stack, group[k] = [k], len(out_v)
            out_v.append(V[v])
            while stack:
                m = stack.pop()
                for q in np.flatnonzero(similar[m] & (group < 0)):
                    group[q] = group[k]
                    stack.append(q)
        new_index[corners] = group
    return _finish(np.array(out_v), new_index.reshape(-1, 3))


def merge(*meshes: Mesh) -> Mesh:
    """Concatenate meshes into one."""
    Vs, Fs, o = [], [], 0
    for V, F in meshes:
        Vs.append(np.asarray(V, dtype=np.float64))
        Fs.append(np.asarray(F, dtype=np.int64) + o)
        o += len(V)
    return _finish(np.concatenate(Vs), np.concatenate(Fs))
