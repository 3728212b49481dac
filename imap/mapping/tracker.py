"""Id tracking: assign the frame's pixels to submaps by ground-truth instance id.

Input: a :class:`~imap.mapping.frame.Frame` and the objects' states. Output: a
:class:`FrameData` (back-projected valid pixels grouped by id) for the later stages, and the
collection updated: new ids get a submap (``kNew``), seen ids are ``kMatched``, all others
``kUnobserved`` until the map manager refines them. Submap poses follow the objects in object mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imap.geometry import pixel_rays
from imap.mapping.config import MappingConfig
from imap.mapping.frame import Frame, ObjectState
from imap.mapping.submap import ChangeState, Submap, SubmapCollection


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


@dataclass
class FrameData:
    """One frame prepared for integration and change detection (valid pixels only).

    Attributes:
        frame: the input frame.
        index: frame counter since the last reset.
        T_cam_world: inverse of ``frame.T_world_cam``.
        pix: (N,) int64 flat pixel indices of valid pixels with an id, grouped by id.
        pts_cam: (3, N) float32 back-projected points of ``pix`` in the camera frame (column-major).
        ranges: (N,) float32 ray length from the camera centre (metres) of ``pix``.
        segments: id -> slice of ``pix``, ``pts_cam`` (columns) and ``ranges`` holding that id's pixels.
        tracked: ids integrated this frame (at least ``min_pixels`` valid pixels).
        new_voxels: id -> newly observed voxels this frame (filled by the integrator).
        new_free_voxels: newly observed free-space voxels this frame (filled by the integrator).
    """

    frame: Frame
    index: int
    T_cam_world: np.ndarray
    pix: np.ndarray
    pts_cam: np.ndarray
    ranges: np.ndarray
    segments: dict[int, slice] = field(default_factory=dict)
    tracked: list[int] = field(default_factory=list)
    new_voxels: dict[int, int] = field(default_factory=dict)
    new_free_voxels: int = 0

    def pixel_count(self, id: int) -> int:
        """Valid pixels of ``id`` in this frame (0 if absent)."""
        sl = self.segments.get(id)
        return 0 if sl is None else sl.stop - sl.start


class IdTracker:
    """Maps instance ids to submaps (creating submaps for new ids) and sets their change states.

    Ids present in the frame but missing from ``objects`` are mapped as ``"background"`` with an
    identity pose (a static world-frame submap).

    Args:
        config: the mapper configuration.

    Examples:
        >>> import numpy as np
        >>> from imap.mapping import MappingConfig, SubmapCollection, Frame, ObjectState
        >>> K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
        >>> inst = np.zeros((80, 80), np.int32); inst[30:50, 30:50] = 5
        >>> f = Frame(np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32), inst, K, np.eye(4))
        >>> col = SubmapCollection()
        >>> data = IdTracker(MappingConfig()).process(f, {5: ObjectState(np.eye(4))}, col, 0)
        >>> data.tracked, col[5].change_state.value
        ([5], 'kNew')
    """

    def __init__(self, config: MappingConfig) -> None:
        self.config = config
        self._ray_key: tuple | None = None
        self._rays: np.ndarray | None = None  # (2, H*W) normalised image coordinates
        self._ray_norm: np.ndarray | None = None  # (H*W,) |(x_n, y_n, 1)|

    def _rays_for(self, K: np.ndarray, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
        key = (H, W, K.tobytes())
        if key != self._ray_key:
            u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
            xn, yn = pixel_rays(K, v.ravel(), u.ravel())
            self._rays = np.stack([xn, yn]).astype(np.float32)
            self._ray_norm = np.sqrt(xn * xn + yn * yn + 1.0).astype(np.float32)
            self._ray_key = key
        return self._rays, self._ray_norm  # type: ignore[return-value]

    def _new_submap(self, id: int, kind: str, submaps: SubmapCollection) -> Submap:
        return Submap(id, kind, store=submaps.store(kind, self.config))

    def process(
        self, frame: Frame, objects: dict[int, ObjectState], submaps: SubmapCollection, index: int
    ) -> FrameData:
        """Group the frame's valid pixels by id, create/match submaps, update their poses."""
        c = self.config
        H, W = frame.shape
        depth = frame.depth_m.reshape(-1)
        inst = frame.instance.reshape(-1)
        valid = (depth > c.depth_min_m) & (depth < c.depth_max_m) & (inst != 0)
        pix = np.flatnonzero(valid)
        ids = inst[pix]
        order = np.argsort(ids, kind="stable")
        pix = pix[order]
        ids = ids[order]
        rays, ray_norm = self._rays_for(frame.K, H, W)
        z = depth[pix]
        pts_cam = np.empty((3, pix.shape[0]), np.float32)
        pts_cam[0] = rays[0, pix] * z
        pts_cam[1] = rays[1, pix] * z
        pts_cam[2] = z
        data = FrameData(
            frame=frame,
            index=index,
            T_cam_world=rigid_inverse(frame.T_world_cam),
            pix=pix,
            pts_cam=pts_cam,
            ranges=z * ray_norm[pix],
        )
        if ids.size:
            starts = np.concatenate([[0], np.flatnonzero(ids[1:] != ids[:-1]) + 1])
            ends = np.concatenate([starts[1:], [ids.size]])
            for s, e in zip(starts.tolist(), ends.tolist()):
                data.segments[int(ids[s])] = slice(s, e)

        for id, sl in data.segments.items():
            if sl.stop - sl.start < c.min_pixels:
                continue
            submap = submaps.get(id)
            if submap is None:
                state = objects.get(id)
                submap = submaps.add(self._new_submap(id, state.kind if state is not None else "background", submaps))
                submap.created_frame = index
                submap.change_state = ChangeState.NEW
            else:
                submap.change_state = ChangeState.MATCHED
            submap.last_seen_frame = index
            submap.seen_frames += 1
            data.tracked.append(id)

        tracked = set(data.tracked)
        world_mode = c.frame == "world"
        for submap in submaps:
            if submap.id not in tracked:
                submap.change_state = ChangeState.UNOBSERVED
            state = objects.get(submap.id)
            if not world_mode and state is not None:
                submap.T_world_submap = state.T_world_obj
        return data
