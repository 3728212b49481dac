"""Map management: submap activity and change detection.

Activity (as panoptic_mapping's ActivityManager): a submap seen in a frame is active; one missed in
``deactivate_after_missed`` consecutive frames becomes inactive (it is kept, and re-activated when
its id is seen again: ids are ground truth here, so nothing is deleted).

Change detection (in the spirit of panoptic_mapping's TsdfRegistrator): for every submap whose id
is not in the frame at all, a cached subset of its observed surface points is projected into the
frame at the submap's current pose. A point is *contradicted* when the frame measures a surface
clearly behind it (the space it occupied is seen free) or a different id at its depth; it is
*occluded* when the measured surface is clearly in front of it. When at least
``change_min_points`` points are contradicted and they make up at least ``change_conflict_fraction``
of the points with evidence, the submap is ``kAbsent`` (moved or removed); otherwise it is
``kPersistent`` once seen in ``persistent_after`` frames, else ``kUnobserved``.
"""

from __future__ import annotations

import numpy as np

from imap.mapping.config import MappingConfig
from imap.mapping.submap import ChangeState, Submap, SubmapCollection
from imap.mapping.tracker import FrameData


class MapManager:
    """Updates activity and change states of all submaps after integration.

    Args:
        config: the mapper configuration.
        seed: seed of the generator that subsamples surface points for change detection.

    Examples:
        >>> from imap.mapping import MappingConfig
        >>> MapManager(MappingConfig()).config.persistent_after
        3
    """

    def __init__(self, config: MappingConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int = 0) -> None:
        """Re-seed the point-subsampling generator."""
        self._rng = np.random.default_rng(seed)

    def process(self, data: FrameData, submaps: SubmapCollection) -> None:
        """Update activity of every submap and the change state of those not tracked this frame."""
        c = self.config
        tracked = set(data.tracked)
        candidates = []  # (submap, its change points): the frame may decide their state; collection order
        for submap in submaps:
            if submap.id in tracked:
                submap.missed_frames = 0
                submap.is_active = True
                continue
            submap.missed_frames += 1
            if submap.missed_frames >= c.deactivate_after_missed:
                submap.is_active = False
            submap.change_state = (ChangeState.PERSISTENT if submap.seen_frames >= c.persistent_after
                                   else ChangeState.UNOBSERVED)
            if c.change_detection and submap.id not in data.segments:
                # in collection order: the point subsets draw from the generator as they are refreshed
                pts = submap.change_points(c.change_points, self._rng)
                if pts.shape[0] >= c.change_min_points:
                    candidates.append((submap, pts))
        in_view = self._in_view([sm for sm, _ in candidates], data)
        for (submap, pts), seen in zip(candidates, in_view):
            if seen and self._contradicted(submap, pts, data):
                submap.change_state = ChangeState.ABSENT

    def _in_view(self, candidates: list[Submap], data: FrameData) -> list[bool]:
        """Per candidate: whether its bounding sphere of change points may reach into the frame.

        One vectorised test for all of them: most unseen submaps are simply out of view, and a
        per-submap test was ~25 us of numpy overhead, 50 times per frame in a kitchen.
        """
        if not candidates:
            return []
        c = self.config
        frame = data.frame
        H, W = frame.shape
        K = frame.K
        T_world_sub = np.stack([s.T_world_submap for s in candidates])  # (n, 4, 4)
        centres = np.stack([s.change_sphere[0] for s in candidates])  # (n, 3) in each submap's frame
        radius = np.array([s.change_sphere[1] for s in candidates])
        cw = np.einsum("nij,nj->ni", T_world_sub[:, :3, :3], centres) + T_world_sub[:, :3, 3]
        T = data.T_cam_world
        cc = cw @ T[:3, :3].T + T[:3, 3]
        z = cc[:, 2]
        keep = (z + radius >= c.depth_min_m) & (z - radius <= c.depth_max_m)
        ahead = z > radius  # a sphere around the camera's plane is kept: no projection test
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * cc[:, 0] / z + K[0, 2]
            v = K[1, 1] * cc[:, 1] / z + K[1, 2]
            r_px = max(K[0, 0], K[1, 1]) * radius / (z - radius)
        outside = (u + r_px < 0) | (u - r_px > W) | (v + r_px < 0) | (v - r_px > H)
        keep &= ~(ahead & outside)
        return keep.tolist()

    def is_contradicted(self, submap: Submap, data: FrameData) -> bool:
        """Whether the frame contradicts the submap's surface at its current pose (see module doc)."""
        c = self.config
        pts = submap.change_points(c.change_points, self._rng)
        if pts.shape[0] < c.change_min_points:
            return False
        return self._in_view([submap], data)[0] and self._contradicted(submap, pts, data)

    def _contradicted(self, submap: Submap, pts: np.ndarray, data: FrameData) -> bool:
        """:meth:`is_contradicted` for a submap with enough change points ``pts`` and its sphere in view."""
        c = self.config
        frame = data.frame
        H, W = frame.shape
        K = frame.K
        T = data.T_cam_world @ submap.T_world_submap
        pc = pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        z = pc[:, 2]
        front = (z > c.depth_min_m) & (z < c.depth_max_m)
        if np.count_nonzero(front) < c.change_min_points:
            return False
        pc, z = pc[front], z[front]
        u = np.floor(K[0, 0] * pc[:, 0] / z + K[0, 2]).astype(np.int64)
        v = np.floor(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(np.int64)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        if np.count_nonzero(inside) < c.change_min_points:
            return False
        u, v, z = u[inside], v[inside], z[inside]
        d = frame.depth_m[v, u].astype(np.float64)
        ids = frame.instance[v, u]
        tol = max(submap.sdf_trunc, 2.0 * submap.voxel_size)
        measured = d > 0
        seen_free = measured & (d > z + tol)
        other_there = measured & (np.abs(d - z) <= tol) & (ids != submap.id)
        conflicts = int(np.count_nonzero(seen_free | other_there))
        evidence = int(np.count_nonzero(measured & (d >= z - tol)))
        return conflicts >= c.change_min_points and conflicts >= c.change_conflict_fraction * max(evidence, 1)
