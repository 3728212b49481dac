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
        for submap in submaps:
            if submap.id in tracked:
                submap.missed_frames = 0
                submap.is_active = True
                continue
            submap.missed_frames += 1
            if submap.missed_frames >= c.deactivate_after_missed:
                submap.is_active = False
            state = ChangeState.PERSISTENT if submap.seen_frames >= c.persistent_after else ChangeState.UNOBSERVED
            if c.change_detection and submap.id not in data.segments and self.is_contradicted(submap, data):
                state = ChangeState.ABSENT
            submap.change_state = state

    def is_contradicted(self, submap: Submap, data: FrameData) -> bool:
        """Whether the frame contradicts the submap's surface at its current pose (see module doc)."""
        c = self.config
        pts = submap.change_points(c.change_points, self._rng)
        if pts.shape[0] < c.change_min_points:
            return False
        frame = data.frame
        H, W = frame.shape
        K = frame.K
        T = data.T_cam_world @ submap.T_world_submap
        # Cheap reject first (most unseen submaps are simply out of view): the bounding sphere.
        centre, radius = submap.change_sphere
        cc = T[:3, :3] @ centre + T[:3, 3]
        if cc[2] + radius < c.depth_min_m or cc[2] - radius > c.depth_max_m:
            return False
        if cc[2] > radius:
            u, v = K[0, 0] * cc[0] / cc[2] + K[0, 2], K[1, 1] * cc[1] / cc[2] + K[1, 2]
            r_px = max(K[0, 0], K[1, 1]) * radius / (cc[2] - radius)
            if u + r_px < 0 or u - r_px > W or v + r_px < 0 or v - r_px > H:
                return False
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
