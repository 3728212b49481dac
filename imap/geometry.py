"""Geometry shared by every layer (numpy only): surface sampling of triangle meshes.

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
