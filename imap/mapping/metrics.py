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

from imap.geometry import sample_mesh_points  # noqa: F401  (re-exported: the metrics' samples)
from imap.mapping.mapper import PanopticMapper


def mesh_area(V: np.ndarray, F: np.ndarray) -> float:
    """Surface area of a triangle mesh."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def raycasting_scene(V: np.ndarray, F: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ``RaycastingScene`` of the triangle mesh ``(V, F)`` (for distance queries)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)), o3d.core.Tensor(np.asarray(F, np.uint32)))
    return scene


def distance_to_mesh(points: np.ndarray, V: np.ndarray, F: np.ndarray,
                     scene: o3d.t.geometry.RaycastingScene | None = None) -> np.ndarray:
    """Unsigned distance of each point to the triangle mesh (Open3D ``RaycastingScene``; pass
    ``scene`` = :func:`raycasting_scene` of the same mesh to reuse one)."""
    if len(points) == 0:
        return np.empty(0)
    if scene is None:
        scene = raycasting_scene(V, F)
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


def accuracy(reconstructed_points: np.ndarray, V: np.ndarray, F: np.ndarray, threshold: float,
             scene: o3d.t.geometry.RaycastingScene | None = None) -> float:
    """Fraction of reconstructed surface points within ``threshold`` of the mesh ``(V, F)`` (0 if none)."""
    if len(reconstructed_points) == 0:
        return 0.0
    return float(np.mean(distance_to_mesh(reconstructed_points, V, F, scene) < threshold))


def to_object_frame(points: np.ndarray, T_world_submap: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
    """Submap-frame points in the frame of the object at its pose ``T_world_obj``."""
    T = np.linalg.inv(T_world_obj) @ T_world_submap
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]


class GroundTruthCache:
    """Ground-truth surface samples and raycasting scenes, made once per mesh and reused.

    Sampling a mesh (area-weighted) and building its ``RaycastingScene`` cost more than the distance
    queries of one evaluation; a kitchen's meshes never change, so one cache per kitchen (or per env)
    makes them once. Entries are keyed by the identity of the ``(V, F)`` arrays and hold references to
    them, so an identity is never reused while its entry lives; at most ``max_meshes`` meshes are
    kept (least recently used first out).

    Examples:
        >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float); F = np.array([[0, 1, 2]])
        >>> cache = GroundTruthCache()
        >>> cache.samples(V, F, 100) is cache.samples(V, F, 100)
        True
    """

    def __init__(self, max_meshes: int = 1024) -> None:
        self.max_meshes = int(max_meshes)
        self._entries: dict[tuple[int, int], dict] = {}

    def _entry(self, V: np.ndarray, F: np.ndarray) -> dict:
        key = (id(V), id(F))
        e = self._entries.pop(key, None)
        if e is None or e["V"] is not V or e["F"] is not F:
            e = {"V": V, "F": F, "samples": {}, "scene": None}
            while len(self._entries) >= self.max_meshes:
                self._entries.pop(next(iter(self._entries)))
        self._entries[key] = e  # most recently used last
        return e

    def samples(self, V: np.ndarray, F: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
        """:func:`sample_mesh_points` ``(V, F, n, seed)``, computed once (do not modify the result)."""
        e = self._entry(V, F)
        got = e["samples"].get((int(n), int(seed)))
        if got is None:
            got = e["samples"][(int(n), int(seed))] = sample_mesh_points(V, F, n, seed)
        return got

    def scene(self, V: np.ndarray, F: np.ndarray) -> o3d.t.geometry.RaycastingScene:
        """:func:`raycasting_scene` of ``(V, F)``, built once."""
        e = self._entry(V, F)
        if e["scene"] is None:
            e["scene"] = raycasting_scene(V, F)
        return e["scene"]

    def clear(self) -> None:
        self._entries.clear()


def object_completeness(mapper: PanopticMapper, id: int, V: np.ndarray, F: np.ndarray, T_world_obj: np.ndarray,
                        n_samples: int = 4000, threshold: float | None = None, seed: int = 0,
                        cache: GroundTruthCache | None = None) -> float:
    """The ``"completeness"`` of :func:`evaluate_object` alone (no iso-surface extraction, no accuracy)."""
    sm = mapper.submaps.get(id)
    if sm is None:
        return 0.0
    thr = sm.voxel_size if threshold is None else float(threshold)
    observed = to_object_frame(sm.observed_points(), sm.T_world_submap, T_world_obj)
    gt = cache.samples(V, F, n_samples, seed) if cache is not None else sample_mesh_points(V, F, n_samples, seed)
    return completeness(gt, observed, thr)


class CompletenessMonitor:
    """Completeness of a mapper's submaps over an episode, recomputed only for submaps that changed.

    A submap's completeness depends only on its observed voxels (a set that only grows, so its size
    identifies it) and on where the submap sits relative to its object
    (``inv(T_world_obj) @ T_world_submap``: the identity in object mode, the object's motion in world
    mode). :meth:`update` recomputes it when either changed since the last evaluation and otherwise
    returns the stored value: the same numbers as evaluating every submap every time.

    Args:
        n_samples: ground-truth samples per object.
        seed: their sampling seed.
        cache: ground-truth samples shared with other evaluations (default: a private one).
    """

    def __init__(self, n_samples: int = 1000, seed: int = 0, cache: GroundTruthCache | None = None) -> None:
        self.n_samples, self.seed = int(n_samples), int(seed)
        self.cache = cache if cache is not None else GroundTruthCache()
        self._last: dict[int, tuple] = {}  # id -> (submap, observed voxels, relative pose bytes, value)
        self.evaluated = 0  # completeness computations since construction (the rest were reused)

    def reset(self) -> None:
        """Forget the stored values (a new episode: the mapper made new submaps)."""
        self._last.clear()

    def update(self, mapper: PanopticMapper, id: int, V: np.ndarray, F: np.ndarray, T_world_obj: np.ndarray) -> float:
        """Completeness of submap ``id`` (as :func:`object_completeness` with this monitor's samples)."""
        sm = mapper.submaps.get(id)
        if sm is None:
            return 0.0
        rel = (np.linalg.inv(T_world_obj) @ sm.T_world_submap).tobytes()
        last = self._last.get(int(id))
        if last is not None and last[0] is sm and last[1] == sm.observed_voxels and last[2] == rel:
            return last[3]
        value = object_completeness(mapper, id, V, F, T_world_obj, self.n_samples, seed=self.seed, cache=self.cache)
        self._last[int(id)] = (sm, sm.observed_voxels, rel, value)
        self.evaluated += 1
        return value


def evaluate_object(
    mapper: PanopticMapper,
    id: int,
    V: np.ndarray,
    F: np.ndarray,
    T_world_obj: np.ndarray,
    n_samples: int = 4000,
    threshold: float | None = None,
    seed: int = 0,
    cache: GroundTruthCache | None = None,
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
        cache: reuse ground-truth samples and raycasting scenes (:class:`GroundTruthCache`).

    Returns:
        ``{"completeness", "accuracy", "observed_voxels", "surface_points"}``.
    """
    sm = mapper.submaps.get(id)
    if sm is None:
        return {"completeness": 0.0, "accuracy": 0.0, "observed_voxels": 0, "surface_points": 0}
    thr = sm.voxel_size if threshold is None else float(threshold)
    surface = to_object_frame(sm.surface_points(mapper.config.mesh_weight_threshold), sm.T_world_submap, T_world_obj)
    return {
        "completeness": object_completeness(mapper, id, V, F, T_world_obj, n_samples, thr, seed, cache),
        "accuracy": accuracy(surface, V, F, thr, None if cache is None else cache.scene(V, F)),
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
