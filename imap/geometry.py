"""Geometry shared by every layer (numpy only): 4x4 pose helpers, surface sampling of triangle meshes,
and the pixel convention with its rays and back-projection (named once, :data:`PIXEL_CENTRE`).

The base layer of imap's geometry (docs/architecture.md): the simulator's visibility checks
(:mod:`imap.sim.visibility`) and the mapping metrics (:mod:`imap.mapping.metrics`) sample the same
ground-truth surfaces with the same function, so a ceiling and a completeness speak of the same points.
"""

from __future__ import annotations

import numpy as np


def sample_mesh_points(V: np.ndarray, F: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly distributed over the surface of the triangle mesh ``(V, F)``.

    Examples:
        >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float); F = np.array([[0, 1, 2]])
        >>> p = sample_mesh_points(V, F, 100)
        >>> p.shape, bool((p[:, 0] + p[:, 1] <= 1 + 1e-9).all())
        ((100, 3), True)
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    tri = rng.choice(F.shape[0], size=n, p=area / area.sum())
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    w0, w1, w2 = 1.0 - r1, r1 * (1.0 - r2), r1 * r2
    return w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]


def translation(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """A 4x4 pure translation."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def rot_z(yaw: float) -> np.ndarray:
    """A 4x4 rotation about z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def rot_y(angle: float) -> np.ndarray:
    """A 4x4 rotation about y by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def rot_x(angle: float) -> np.ndarray:
    """A 4x4 rotation about x by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[1, 1], T[1, 2], T[2, 1], T[2, 2] = c, -s, s, c
    return T


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 pose of a SAPIEN camera entity (x forward, y left, z up) at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, np.float64)
    fwd = np.asarray(target, np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.asarray(up, np.float64)
    if abs(float(fwd @ up)) > 0.999:
        up = np.array([1.0, 0.0, 0.0]) if abs(fwd[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    left = np.cross(up, fwd)
    left /= np.linalg.norm(left)
    T = np.eye(4)
    T[:3, :3] = np.stack([fwd, left, np.cross(fwd, left)], axis=1)
    T[:3, 3] = eye
    return T


# --------------------------------------------------------------------------- pixels and rays
PIXEL_CENTRE = 0.5
"""imap's pixel convention (SAPIEN's ``K``): pixel ``u`` covers ``[u, u + 1)``, its centre is
``u + 0.5``, and ``K``'s principal point is ``(W / 2, H / 2)``. ROS and OpenCV put pixel centres at
integers: :func:`imap.io.ros.ros_intrinsics` shifts ``K`` by this when exporting."""


def pixel_rays(K: np.ndarray, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """``(x / z, y / z)`` of the camera rays through the centres of pixels ``(rows, cols)`` (any
    broadcastable shapes; OpenCV camera axes: x right, y down, z forward)."""
    return (cols + PIXEL_CENTRE - K[0, 2]) / K[0, 0], (rows + PIXEL_CENTRE - K[1, 2]) / K[1, 1]


def back_project(K: np.ndarray, rows, cols, z) -> np.ndarray:
    """(3, N) camera-frame points of pixels ``(rows, cols)`` at depth ``z`` (metres along the camera z
    axis, the env's ``depth``)."""
    x, y = pixel_rays(K, rows, cols)
    return np.stack([x * z, y * z, z])

