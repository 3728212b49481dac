"""What the agent's camera can see of a kitchen from its reachable poses, by ray casting (Open3D's
``RaycastingScene``): the visibility ceiling (``imap-eval ceiling``) and the takeability check of
the cluttered world.

A *pose* is a reachable grid cell's centre at the camera's eye height, one of the headings
(``360 / rotate_deg``) and one of the pitches (``pitch_min_deg .. pitch_max_deg`` in ``look_deg``
steps) the agent can take. The camera's centre does not depend on heading or pitch
(:meth:`imap.sim.agent.AgentCamera.T_world_entity`), so occlusion is decided once per cell (one ray
from the cell's camera centre to each point) and the frustum once per pose.

A point is *seen* from a cell when the first surface its ray meets is the point itself (within
``EPS`` m) and some pose of that cell has it inside the image with a depth in the mapper's range.
Everything in the scene occludes: room, furniture, doors and drawers, and the other objects.
Pure numpy and Open3D; no renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

EPS = 0.003  # m: a ray that stops this close before the point reached it


@dataclass(frozen=True)
class PoseSet:
    """The camera poses the agent can take: cell centres x headings x pitches.

    Attributes:
        origins: (C, 3) camera centres (reachable cell centres at eye height).
        yaws: (Y,) headings (rad, about +z, 0 = +x).
        pitches: (P,) pitches (rad, positive looks down).
        tan_half_x / tan_half_y: tangents of the half fields of view.
        depth_min / depth_max: the range of depths (m along the optical axis) that counts.
    """

    origins: np.ndarray
    yaws: np.ndarray
    pitches: np.ndarray
    tan_half_x: float
    tan_half_y: float
    depth_min: float
    depth_max: float

    @classmethod
    def of_world(cls, world, depth_min: float = 0.1, depth_max: float = 5.0) -> "PoseSet":
        """Every pose of ``world``'s (a :class:`~imap.sim.world.KitchenWorld` after ``reset``) agent."""
        cfg, grid = world.cfg, world.kitchen.grid
        centres = np.array([grid.cell_center(int(i), int(j)) for i, j in grid.reachable_cells], np.float64)
        origins = np.column_stack([centres, np.full(len(centres), cfg.camera.eye_height)])
        n_yaw = int(round(360.0 / cfg.rotate_deg))
        lo, hi = int(round(cfg.pitch_min_deg / cfg.look_deg)), int(round(cfg.pitch_max_deg / cfg.look_deg))
        tan_y = np.tan(np.deg2rad(cfg.camera.fovy_deg) / 2)
        tan_x = tan_y * cfg.camera.width / cfg.camera.height
        return cls(origins, np.arange(n_yaw) * np.deg2rad(cfg.rotate_deg),
                   np.arange(lo, hi + 1) * np.deg2rad(cfg.look_deg), float(tan_x), float(tan_y),
                   float(max(depth_min, cfg.camera.near)), float(min(depth_max, cfg.camera.far)))


def kitchen_scene(kitchen, exclude: set[int] | frozenset[int] = frozenset()) -> o3d.t.geometry.RaycastingScene:
    """The kitchen's visual meshes at their current poses (every id but ``exclude``) in one
    ``RaycastingScene``; geometry ids are in ``kitchen.infos`` order (skipping excluded ids)."""
    scene = o3d.t.geometry.RaycastingScene()
    for info in kitchen.infos[1:]:
        if info.id in exclude or len(info.mesh_triangles) == 0:
            continue
        scene.add_triangles(o3d.core.Tensor(world_points(info.mesh_vertices, info.T_world_obj).astype(np.float32)),
                            o3d.core.Tensor(np.asarray(info.mesh_triangles, np.uint32)))
    return scene


def world_points(P: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.asarray(P, np.float64) @ T[:3, :3].T + T[:3, 3]


def unoccluded(scene, origins: np.ndarray, points: np.ndarray, eps: float = EPS) -> np.ndarray:
    """(C, N) bool: the ray from each origin to each point meets nothing before the point."""
    C, N = len(origins), len(points)
    if C == 0 or N == 0:
        return np.zeros((C, N), bool)
    d = points[None, :, :] - origins[:, None, :]  # (C, N, 3)
    dist = np.linalg.norm(d, axis=2)
    rays = np.concatenate([np.broadcast_to(origins[:, None, :], d.shape), d / np.maximum(dist, 1e-9)[..., None]],
                          axis=2).reshape(-1, 6).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy().reshape(C, N)
    return t >= dist - eps


def in_view(poses: PoseSet, d: np.ndarray) -> np.ndarray:
    """(M,) bool: some heading x pitch has the camera-to-point vector ``d`` (M, 3) in its image with a
    depth in ``[depth_min, depth_max]``. Exact over every pose (no heading is skipped): vectors
    already seen drop out after each heading."""
    d = np.asarray(d, np.float64)
    seen = np.zeros(len(d), bool)
    todo = np.arange(len(d))
    cp, sp = np.cos(poses.pitches), np.sin(poses.pitches)
    for yaw in poses.yaws:
        if len(todo) == 0:
            break
        dd = d[todo]
        a = dd[:, 0] * np.cos(yaw) + dd[:, 1] * np.sin(yaw)  # forward (heading frame)
        b = np.abs(-dd[:, 0] * np.sin(yaw) + dd[:, 1] * np.cos(yaw))  # left
        cz = dd[:, 2]
        hit = np.zeros(len(todo), bool)
        for c, s_ in zip(cp, sp):
            x = c * a - s_ * cz  # along the optical axis (the camera's depth)
            hit |= ((x >= poses.depth_min) & (x <= poses.depth_max) & (b <= poses.tan_half_x * x)
                    & (np.abs(s_ * a + c * cz) <= poses.tan_half_y * x))
        seen[todo[hit]] = True
        todo = todo[~hit]
    return seen


def seen_from_any_pose(scene, poses: PoseSet, points: np.ndarray, candidates: np.ndarray | None = None,
                       chunk: int = 32) -> np.ndarray:
    """(N,) bool: the point is seen (unoccluded and in view) from at least one pose. Only
    ``candidates`` (a bool mask; default: every point) are tested; the rest are False."""
    points = np.asarray(points, np.float64)
    seen = np.zeros(len(points), bool)
    todo_mask = np.ones(len(points), bool) if candidates is None else np.asarray(candidates, bool).copy()
    for c0 in range(0, len(poses.origins), chunk):
        todo = np.flatnonzero(todo_mask & ~seen)
        if len(todo) == 0:
            break
        o = poses.origins[c0:c0 + chunk]
        vis = unoccluded(scene, o, points[todo])  # (C, n)
        ci, pi = np.nonzero(vis)
        if len(ci) == 0:
            continue
        hit = in_view(poses, points[todo][pi] - o[ci])
        seen[todo[pi[hit]]] = True
    return seen


def takeable(scene, poses: PoseSet, points: np.ndarray, reach: float, min_points: int = 3,
             own_fraction: float = 0.3) -> tuple[bool, tuple[int, int, int] | None]:
    """Whether the centre-cell rule of ``take`` (:class:`imap.sim.targets.CentreCell`) can pick the
    object whose surface samples are ``points`` from some pose, and a ``(cell, yaw index, pitch
    index)`` that does.

    A geometric stand-in for rendering every pose: from a cell, the object's unoccluded samples
    are its pixels; a pose takes it when at least ``min_points`` of them lie in the centre cell
    (the central fifth of the image both ways), one of those within ``reach``, and they are at
    least ``own_fraction`` (the rule's 0.3) of its samples in that pose's image. Only cells within
    ``reach`` (horizontally) of the object and, per cell, the two headings on either side of the
    object's direction can have it in the centre cell (the cell spans a fifth of the field of
    view, less than the heading step), so only those are tested.
    """
    centre_xy = points[:, :2].mean(axis=0)
    cells = np.flatnonzero(np.linalg.norm(poses.origins[:, :2] - centre_xy, axis=1) <= reach)
    if len(cells) == 0:
        return False, None
    o = poses.origins[cells]
    vis = unoccluded(scene, o, points)  # (C, N)
    keep = vis.sum(axis=1) >= min_points
    if not keep.any():
        return False, None
    cells, o, vis = cells[keep], o[keep], vis[keep]
    d = points[None, :, :] - o[:, None, :]  # (C, N, 3)
    in_reach = np.linalg.norm(d, axis=2) <= reach
    step = poses.yaws[1] - poses.yaws[0] if len(poses.yaws) > 1 else 2 * np.pi
    az = np.arctan2(centre_xy[1] - o[:, 1], centre_xy[0] - o[:, 0]) % (2 * np.pi)
    k0 = np.floor(az / step).astype(np.int64)
    yaw_idx = np.stack([k0, k0 + 1], axis=0) % len(poses.yaws)  # (2, C)
    yaw = poses.yaws[yaw_idx][:, None, :, None]  # (2, 1, C, 1)
    p = poses.pitches[None, :, None, None]  # (1, P, 1, 1)
    a = d[None, None, :, :, 0] * np.cos(yaw) + d[None, None, :, :, 1] * np.sin(yaw)
    b = -d[None, None, :, :, 0] * np.sin(yaw) + d[None, None, :, :, 1] * np.cos(yaw)
    cz = d[None, None, :, :, 2]
    x = np.cos(p) * a - np.sin(p) * cz
    z = np.sin(p) * a + np.cos(p) * cz  # (2, P, C, N)
    image = vis & (x >= poses.depth_min) & (np.abs(b) <= poses.tan_half_x * x) & (np.abs(z) <= poses.tan_half_y * x)
    centre = image & (np.abs(b) <= 0.2 * poses.tan_half_x * x) & (np.abs(z) <= 0.2 * poses.tan_half_y * x)
    n_c = centre.sum(axis=3)
    ok = (n_c >= min_points) & (centre & in_reach).any(axis=3) & (n_c >= own_fraction * np.maximum(image.sum(axis=3), 1))
    if not ok.any():
        return False, None
    y, ip, c = (int(v[0]) for v in np.nonzero(ok))
    return True, (int(cells[c]), int(yaw_idx[y, c]), ip)
