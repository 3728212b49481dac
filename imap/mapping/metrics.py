"""Reconstruction metrics against ground-truth meshes (no scipy: Open3D does the distance queries).

* completeness: fraction of points sampled uniformly (area-weighted) on the ground-truth mesh that
  lie within ``threshold`` (default: one voxel) of an *observed* voxel of the submap;
* accuracy: fraction of the submap's reconstructed iso-surface (zero-crossing) points that lie
  within ``threshold`` of the ground-truth mesh.

Ground-truth meshes are ``(V, F)`` arrays in the object's frame.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from imap.mapping.mapper import PanopticMapper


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


def mesh_area(V: np.ndarray, F: np.ndarray) -> float:
    """Surface area of a triangle mesh."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def distance_to_mesh(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned distance of each point to the triangle mesh (Open3D ``RaycastingScene``)."""
    if len(points) == 0:
        return np.empty(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64)


def distance_to_points(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Distance of each query point to its nearest reference point (inf if there are none)."""
    if len(query) == 0:
        return np.empty(0)
    if len(reference) == 0:
        return np.full(len(query), np.inf)
    q = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(query, np.float64)))
    r = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(reference, np.float64)))
    return np.asarray(q.compute_point_cloud_distance(r))


def completeness(gt_points: np.ndarray, observed_points: np.ndarray, threshold: float) -> float:
    """Fraction of ground-truth surface samples within ``threshold`` of an observed point."""
    if len(gt_points) == 0:
        return 0.0
    return float(np.mean(distance_to_points(gt_points, observed_points) < threshold))


def accuracy(reconstructed_points: np.ndarray, V: np.ndarray, F: np.ndarray, threshold: float) -> float:
    """Fraction of reconstructed surface points within ``threshold`` of the mesh ``(V, F)`` (0 if none)."""
    if len(reconstructed_points) == 0:
        return 0.0
    return float(np.mean(distance_to_mesh(reconstructed_points, V, F) < threshold))


def to_object_frame(points: np.ndarray, T_world_submap: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
    """Submap-frame points in the frame of the object at its pose ``T_world_obj``."""
    T = np.linalg.inv(T_world_obj) @ T_world_submap
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]


def evaluate_object(
    mapper: PanopticMapper,
    id: int,
    V: np.ndarray,
    F: np.ndarray,
    T_world_obj: np.ndarray,
    n_samples: int = 4000,
    threshold: float | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """Completeness and accuracy of submap ``id`` against its ground-truth mesh.

    Works in both mapping frames: submap points are brought into the object's frame through the
    submap's pose and the object's *current* pose ``T_world_obj``.

    Args:
        mapper: the mapper holding the submap.
        id: instance id.
        V, F: ground-truth mesh in the object's frame.
        T_world_obj: current object pose.
        n_samples: ground-truth surface samples for completeness.
        threshold: distance threshold in metres (default: the submap's voxel size).
        seed: sampling seed.

    Returns:
        ``{"completeness", "accuracy", "observed_voxels", "surface_points"}``.
    """
    sm = mapper.submaps.get(id)
    if sm is None:
        return {"completeness": 0.0, "accuracy": 0.0, "observed_voxels": 0, "surface_points": 0}
    thr = sm.voxel_size if threshold is None else float(threshold)
    observed = to_object_frame(sm.observed_points(), sm.T_world_submap, T_world_obj)
    surface = to_object_frame(sm.surface_points(mapper.config.mesh_weight_threshold), sm.T_world_submap, T_world_obj)
    gt = sample_mesh_points(V, F, n_samples, seed)
    return {
        "completeness": completeness(gt, observed, thr),
        "accuracy": accuracy(surface, V, F, thr),
        "observed_voxels": sm.observed_voxels,
        "surface_points": int(len(surface)),
    }


def primitive_mesh(kind: str, half_size=None, radius: float | None = None,
                   half_length: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth ``(V, F)`` of a primitive centred at its frame's origin, SAPIEN conventions.

    Args:
        kind: ``"box"`` (``half_size``), ``"sphere"`` (``radius``) or ``"cylinder"`` (``radius``,
            ``half_length``; axis = local x as in SAPIEN).
    """
    if kind == "box":
        hs = np.asarray(half_size, np.float64)
        m = o3d.geometry.TriangleMesh.create_box(*(2 * hs))
        m.translate(-hs)
    elif kind == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=30)
    elif kind == "cylinder":
        m = o3d.geometry.TriangleMesh.create_cylinder(radius, 2 * half_length, resolution=48, split=1)
        R = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # open3d's z axis -> x axis
        m.rotate(R, center=(0, 0, 0))
    else:
        raise ValueError(f"unknown primitive kind {kind!r}")
    return np.asarray(m.vertices), np.asarray(m.triangles)
