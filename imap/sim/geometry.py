"""Ground-truth geometry of spec shapes, for mapping metrics and for tests (numpy only).

The meshes here are what the renderer shows: boxes are exact; SAPIEN's cylinders (axis = local x)
and spheres are tessellated with their vertices on the true surface, so with the default 32
segments the error is below 0.5 % of the radius. Mesh shapes are taken as they are.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from imap.sim import meshgen
from imap.sim.spec import Shape


def transform_points(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to (N, 3) points."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(P, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def shape_mesh(shape: Shape, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The surface of ``shape`` in its body frame: ``(V float64 (N, 3), F int64 (M, 3))``."""
    if shape.kind == "box":
        V, F = meshgen.box_mesh(shape.half_size)
    elif shape.kind == "cylinder":
        V, F = meshgen.cylinder_mesh(shape.radius, shape.half_length, segments)
    elif shape.kind == "sphere":
        V, F = meshgen.sphere_mesh(shape.radius, max(segments // 2, 4), segments)
    elif shape.kind == "mesh":
        V, F = shape.vertices, shape.triangles
    else:  # Shape validates kind, so this is a programming error
        raise ValueError(f"unknown shape kind {shape.kind!r}")
    return transform_points(shape.T_body_shape, V), np.asarray(F, dtype=np.int64)


def body_mesh(shapes: Iterable[Shape], visual_only: bool = True,
              segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """All (visual, by default) shapes of a body as one mesh in the body frame."""
    Vs, Fs, o = [], [], 0
    for s in shapes:
        if visual_only and not s.visual:
            continue
        V, F = shape_mesh(s, segments)
        Vs.append(V)
        Fs.append(F + o)
        o += len(V)
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(Vs), np.concatenate(Fs)


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area of each triangle."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Volume enclosed by a closed mesh; positive when its faces point outward."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def sample_surface(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly distributed over the mesh surface (area-weighted), (n, 3)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    a = face_areas(V, F)
    if a.sum() <= 0:
        raise ValueError("mesh has no area")
    face = rng.choice(len(F), size=n, p=a / a.sum())
    u, v = rng.random(n), rng.random(n)
    s = np.sqrt(u)  # the square root makes the barycentric samples uniform over each triangle
    b0, b1, b2 = 1.0 - s, s * (1.0 - v), s * v
    tri = V[F[face]]
    return b0[:, None] * tri[:, 0] + b1[:, None] * tri[:, 1] + b2[:, None] * tri[:, 2]


def _closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p (broadcast arrays, last axis 3).

    Ericson, Real-Time Collision Detection, 5.1.5: pick the Voronoi region of p.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def div(x, y):
        return x / np.where(np.abs(y) < 1e-30, 1e-30, y)

    on_ab = a + div(d1, d1 - d3)[..., None] * ab
    on_ac = a + div(d2, d2 - d6)[..., None] * ac
    w_bc = div(d4 - d3, (d4 - d3) + (d5 - d6))
    on_bc = b + w_bc[..., None] * (c - b)
    den = div(1.0, va + vb + vc)
    inside = a + (vb * den)[..., None] * ab + (vc * den)[..., None] * ac
    conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
             (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
             (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    out = inside
    # later assignments win, so apply the conditions in reverse priority order
    for cond, val in reversed(list(zip(conds, [a, b, on_ab, c, on_ac, on_bc]))):
        out = np.where(cond[..., None], np.broadcast_to(val, out.shape), out)
    return out


def point_mesh_distance(P: np.ndarray, V: np.ndarray, F: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Unsigned distance of each point to the mesh surface (exact, brute force over faces), (N,)."""
    P = np.asarray(P, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    a, b, c = (V[F[:, k]][None] for k in range(3))
    out = np.empty(len(P))
    for i in range(0, len(P), chunk):
        p = P[i:i + chunk, None, :]
        q = _closest_on_triangles(p, a, b, c)
        out[i:i + chunk] = np.sqrt(((q - p) ** 2).sum(-1).min(1))
    return out


def ray_mesh(origin, direction, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All intersections of a ray with a mesh (Moller-Trumbore), sorted by distance.

    Returns:
        ``(t, facing)``: ray parameters of the hits (``origin + t * direction``, t > 0), and for each
        hit the dot product of the unit face normal with the ray direction (< 0: hit the front side).
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    pv = np.cross(d, e2)
    det = (e1 * pv).sum(1)
    ok = np.abs(det) > 1e-15
    inv = 1.0 / np.where(ok, det, 1.0)
    tv = o - a
    u = (tv * pv).sum(1) * inv
    qv = np.cross(tv, e1)
    v = (qv * d).sum(1) * inv
    t = (qv * e2).sum(1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-12)
    n = np.cross(e1, e2)
    facing = (n @ d) / np.maximum(np.linalg.norm(n, axis=1) * np.linalg.norm(d), 1e-30)
    order = np.argsort(t[hit])
    return t[hit][order], facing[hit][order]
