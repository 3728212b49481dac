"""Mapping without ground-truth instances: a frame's predicted segments tracked into submaps.

The :class:`~imap.mapping.PanopticMapper` takes each pixel's instance id from the simulator. A robot
has a segmentation instead: per frame, anonymous segments (labels 1..n that mean nothing from one
frame to the next). :class:`SegmentingMapper` gives them lasting ids the way panoptic_mapping's
projective id tracker does, and then maps exactly as the ground-truth mapper:

1. :func:`split_instances`: a class-agnostic *object* mask and an *edge* mask (a segmentation
   network's, :mod:`imap.models.segmentation`) to instances: connected components of the object
   pixels that are neither edge nor across a depth jump, grown back over the pixels they left out.
2. :class:`SegmentTracker`: each known submap is rendered into the frame from points kept in the
   world frame (its own pixels of earlier frames, back-projected; a point hidden behind the measured
   depth does not count); each segment takes the submap whose footprint covers the largest part of
   it (one to one, at least ``overlap_threshold`` of the segment: a segment of an object half out of
   view or half hidden still matches, where the IoU of panoptic_mapping's tracker would not) or a new
   id. Everything with valid depth outside the segments is one static background submap; segments of
   fewer than ``min_pixels`` are not mapped.
3. The frame, relabelled with these ids, goes through the ground-truth mapper's stages unchanged.

Predicted segments carry no object pose, so submaps live in the world frame
(``MappingConfig.frame = "world"``): an object moved away leaves its submap behind, and where it is
put down a new one starts (panoptic_mapping's behaviour without its object tracking).

**Scoring against the ground truth** (evaluation only; the mapper never reads it): every frame the
mapper counts which ground-truth id each of its submaps' pixels had (``frame.instance``) and keeps
the object's pose at the frame the submap was created. :meth:`SegmentingMapper.scored` is a view that
answers ``submaps.get(gt_id)`` with the submap that holds the most pixels of that object among those
it mostly covers, placed where the object is now (its pose now times the inverse of its pose at the
submap's creation), so that :func:`~imap.mapping.metrics.evaluate_object` and
:class:`~imap.mapping.metrics.CompletenessMonitor` score it against the object's mesh as they score
the ground-truth mapper's submaps. An object split over several submaps is scored by its best one; a
submap that merges two objects counts for the one it covers most and its other points lower its
accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from imap.mapping.config import MappingConfig
from imap.mapping.frame import Frame, ObjectState
from imap.mapping.mapper import PanopticMapper
from imap.mapping.submap import Submap


def split_instances(object_mask: np.ndarray, depth_m: np.ndarray, edge_mask: np.ndarray | None = None,
                    min_pixels: int = 4, depth_jump_m: float = 0.04, depth_jump_fraction: float = 0.04,
                    grow: int = 2) -> np.ndarray:
    """Instances (int32 (H, W), 0: none, 1..n) from a class-agnostic object mask.

    A pixel is a *seed* pixel when it is an object pixel with depth, not an edge pixel, and not the
    far side of a depth jump to a 4-neighbour (``|dz| > depth_jump_m + depth_jump_fraction * z``:
    one object in front of another). Seeds are grouped into 4-connected components
    (``cv2.connectedComponents``); components of fewer than ``min_pixels`` are dropped; the object
    pixels left out (edges, jump pixels) take the label of a labelled 4-neighbour at a similar depth,
    ``grow`` times; the object pixels still unlabelled after that (a small object whose pixels are all
    rim has no seed) are components of their own, again of at least ``min_pixels``.

    Examples:
        >>> import numpy as np
        >>> m = np.zeros((6, 8), bool); m[1:5, 1:3] = m[1:5, 5:7] = True
        >>> split_instances(m, np.ones((6, 8), np.float32), min_pixels=2)[2]
        array([0, 1, 1, 0, 0, 2, 2, 0], dtype=int32)
    """
    obj = np.asarray(object_mask, bool)
    z = np.asarray(depth_m, np.float32)
    if obj.shape != z.shape or obj.ndim != 2:
        raise ValueError(f"split_instances: object mask {obj.shape} and depth {z.shape} must be one (H, W)")
    obj = obj & (z > 0)
    seed = obj.copy() if edge_mask is None else obj & ~np.asarray(edge_mask, bool)
    far = np.zeros_like(obj)
    for axis in (0, 1):  # the far pixel of each neighbour pair across a depth jump
        a, b = (z[:-1], z[1:]) if axis == 0 else (z[:, :-1], z[:, 1:])
        jump = np.abs(a - b) > depth_jump_m + depth_jump_fraction * np.minimum(a, b)
        if axis == 0:
            far[:-1] |= jump & (a > b)
            far[1:] |= jump & (b > a)
        else:
            far[:, :-1] |= jump & (a > b)
            far[:, 1:] |= jump & (b > a)
    seed &= ~far
    n, labels = cv2.connectedComponents(seed.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    if n > 1:
        sizes = np.bincount(labels.ravel(), minlength=n)
        keep = sizes >= int(min_pixels)
        keep[0] = False
        remap = np.zeros(n, np.int32)
        remap[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
        labels = remap[labels]
    labels = labels.astype(np.int32)
    for _ in range(int(grow)):  # edge and jump pixels back to a neighbour's label
        todo = obj & (labels == 0)
        if not todo.any():
            break
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            src = np.roll(labels, (dr, dc), axis=(0, 1))
            zs = np.roll(z, (dr, dc), axis=(0, 1))
            ok = todo & (src > 0) & (np.abs(zs - z) <= depth_jump_m + depth_jump_fraction * z)
            if dr == -1:
                ok[-1] = False
            elif dr == 1:
                ok[0] = False
            elif dc == -1:
                ok[:, -1] = False
            else:
                ok[:, 0] = False
            labels[ok] = src[ok]
            todo &= ~ok
    rest = obj & (labels == 0)  # object pixels no seed reached (a small object that is all rim): their own instances
    if rest.sum() >= int(min_pixels):
        n, extra = cv2.connectedComponents(rest.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        sizes = np.bincount(extra.ravel(), minlength=n)
        keep = sizes >= int(min_pixels)
        keep[0] = False
        remap = np.zeros(n, np.int32)
        remap[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32) + int(labels.max())
        labels = np.where(rest, remap[extra], labels)
    return labels


@dataclass
class _Track:
    points_world: np.ndarray  # (N, 3) float32 samples of its pixels over the frames it was seen in
    created_frame: int


class SegmentTracker:
    """Lasting ids for a frame's anonymous segments, by projective overlap with the known submaps.

    Args:
        first_id: the background submap's id; object submaps get ``first_id + 1, first_id + 2, ...``
            (give the ground truth's ``max_ids`` so that the two id spaces cannot be confused).
        overlap_threshold: a segment matches a submap when the submap's rendered footprint (dilated by
            one pixel) covers at least this fraction of the segment's pixels.
        min_pixels: smaller segments are left out of the map (0 in the output).
        points_per_frame: points a matched segment adds to its submap's samples each frame.
        max_points: samples kept per submap (a random subset once full: the local generator of ``seed``).
        occlusion_m: a sample farther than the frame's depth at its pixel by more than this is hidden.
        seed: the generator of the subsampling.
    """

    def __init__(self, first_id: int, overlap_threshold: float = 0.5, min_pixels: int = 4, points_per_frame: int = 64,
                 max_points: int = 512, occlusion_m: float = 0.05, seed: int = 0) -> None:
        self.background_id = int(first_id)
        self.overlap_threshold, self.min_pixels = float(overlap_threshold), int(min_pixels)
        self.points_per_frame, self.max_points = int(points_per_frame), int(max_points)
        self.occlusion_m = float(occlusion_m)
        self._seed = int(seed)
        self.reset()

    def reset(self) -> None:
        self.tracks: dict[int, _Track] = {}
        self._next = self.background_id + 1
        self._rng = np.random.default_rng(self._seed)

    def _overlaps(self, seg: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
                  n_seg: int) -> tuple[list[int], np.ndarray]:
        """``(track ids, inter)``: ``inter[k, s]`` = pixels of segment ``s`` inside track ``k``'s footprint
        (its visible samples' pixels, dilated by one pixel), all tracks at once."""
        H, W = depth_m.shape
        tids = list(self.tracks)
        if not tids:
            return tids, np.zeros((0, n_seg + 1), np.int64)
        pts = np.concatenate([self.tracks[t].points_world for t in tids])
        owner = np.repeat(np.arange(len(tids)), [len(self.tracks[t].points_world) for t in tids])
        p = pts @ T_cam_world[:3, :3].T.astype(np.float32) + T_cam_world[:3, 3].astype(np.float32)
        z = p[:, 2]
        front = z > 1e-3
        p, z, owner = p[front], z[front], owner[front]
        col = np.floor(K[0, 0] * p[:, 0] / z + K[0, 2]).astype(np.int64)
        row = np.floor(K[1, 1] * p[:, 1] / z + K[1, 2]).astype(np.int64)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        col, row, z, owner = col[inside], row[inside], z[inside], owner[inside]
        measured = depth_m[row, col]
        visible = (measured > 0) & (z <= measured + self.occlusion_m)
        col, row, owner = col[visible], row[visible], owner[visible]
        # the 3 x 3 neighbourhood of each hit pixel, then one (track, pixel) pair each
        dr, dc = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
        r = (row[:, None] + dr.ravel()).ravel()
        c = (col[:, None] + dc.ravel()).ravel()
        o = np.repeat(owner, 9)
        ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        key = np.unique(o[ok] * (H * W) + r[ok] * W + c[ok])
        k, pix = np.divmod(key, H * W)
        lab = seg[pix]
        hit = lab > 0
        inter = np.bincount(k[hit] * (n_seg + 1) + lab[hit], minlength=len(tids) * (n_seg + 1))
        return tids, inter.reshape(len(tids), n_seg + 1)

    def track(self, segments: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
              frame_index: int, valid: np.ndarray) -> np.ndarray:
        """The frame's lasting ids (int32 (H, W): 0 where ``valid`` is false, the background id on
        valid pixels outside every segment), updating the submaps' samples."""
        H, W = segments.shape
        T_cam_world = np.linalg.inv(T_world_cam)
        seg = segments.ravel().astype(np.int64)
        n_seg = int(seg.max()) if seg.size else 0
        seg_sizes = np.bincount(seg, minlength=n_seg + 1)
        small = seg_sizes < self.min_pixels
        small[0] = False
        if small.any():  # too small to map: neither object nor background
            seg = np.where(small[seg], -1, seg)
            seg_sizes[small] = 0
        tids, inter = self._overlaps(seg, depth_m, K, T_cam_world, n_seg)
        covered = inter / np.maximum(seg_sizes, 1)[None, :]
        covered[:, 0] = 0.0
        ks, ss = np.nonzero(covered >= self.overlap_threshold)
        pairs = [(float(covered[k, s]), int(s), tids[k]) for k, s in zip(ks.tolist(), ss.tolist())]
        assign = np.zeros(n_seg + 1, np.int64)
        used = set()
        for _, s, tid in sorted(pairs, reverse=True):  # greedy, one to one, best overlap first
            if assign[s] == 0 and tid not in used:
                assign[s] = tid
                used.add(tid)
        for s in range(1, n_seg + 1):
            if seg_sizes[s] and assign[s] == 0:
                assign[s] = self._next
                self.tracks[self._next] = _Track(np.zeros((0, 3), np.float32), frame_index)
                self._next += 1
        out = np.where(valid.ravel(), self.background_id, 0).astype(np.int32)
        out[seg < 0] = 0
        inseg = seg > 0
        out[inseg] = assign[seg[inseg]]
        # each segment's pixels, back-projected, join its submap's samples
        rows, cols = np.divmod(np.flatnonzero(inseg), W)
        z = depth_m[rows, cols]
        xs = (cols + 0.5 - K[0, 2]) / K[0, 0] * z
        ys = (rows + 0.5 - K[1, 2]) / K[1, 1] * z
        pts = np.stack([xs, ys, z], axis=1) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        owner = assign[seg[inseg]]
        for tid in np.unique(owner):
            mine = pts[owner == tid].astype(np.float32)
            if len(mine) > self.points_per_frame:
                mine = mine[self._rng.choice(len(mine), self.points_per_frame, replace=False)]
            tr = self.tracks[int(tid)]
            kept = np.concatenate([tr.points_world, mine])
            if len(kept) > self.max_points:
                kept = kept[self._rng.choice(len(kept), self.max_points, replace=False)]
            tr.points_world = kept
        return out.reshape(H, W)


class SegmentingMapper(PanopticMapper):
    """A :class:`PanopticMapper` whose instance ids come from predicted segments (module docstring).

    Args:
        config: mapper settings; ``frame`` must be ``"world"``.
        first_id: id of the background submap; object submaps above it.
        tracker: the :class:`SegmentTracker` options beside ``first_id``.

    Examples:
        >>> import numpy as np
        >>> from imap.mapping import MappingConfig, Frame, ObjectState
        >>> K = np.array([[40.0, 0, 40], [0, 40.0, 40], [0, 0, 1]])
        >>> gt = np.full((80, 80), 2, np.int32); gt[30:50, 30:50] = 5
        >>> seg = (gt == 5).astype(np.int32)
        >>> m = SegmentingMapper(MappingConfig(frame="world", free_space_voxel_size=0), first_id=64)
        >>> out = m.integrate(Frame(np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32), gt, K, np.eye(4)),
        ...                   {5: ObjectState(np.eye(4)), 2: ObjectState(np.eye(4), "background")}, seg)
        >>> sorted(out["objects"]), m.scored().submaps.get(5).id
        ([64, 65], 65)
        >>> m.scored() is m.scored()  # one view per integrated frame
        True
        >>> view = m.scored(); _ = m.integrate(Frame(np.zeros((80, 80, 3), np.uint8), np.ones((80, 80), np.float32), gt,
        ...     K, np.eye(4)), {5: ObjectState(np.eye(4)), 2: ObjectState(np.eye(4), "background")}, seg)
        >>> m.scored() is view  # a new frame: a new view
        False
    """

    def __init__(self, config: MappingConfig | None = None, first_id: int = 1024, **tracker) -> None:
        config = config if config is not None else MappingConfig(frame="world")
        if config.frame != "world":
            raise ValueError("mapping from predicted segments needs mapping.mapper.frame: world "
                             f"(a predicted segment has no object pose), got {config.frame!r}")
        super().__init__(config)
        self.segment_tracker = SegmentTracker(first_id, **tracker)
        self._votes: dict[int, dict[int, int]] = {}  # submap id -> {ground-truth id: pixels}
        self._created_pose: dict[tuple[int, int], np.ndarray] = {}  # (submap, gt id) -> object pose when first voted
        self._gt_pose: dict[int, np.ndarray] = {}  # gt id -> its latest pose
        self._placed: dict[int, _PlacedSubmap] = {}  # gt id -> its view (kept: the completeness cache sees one object)
        self._scored: ScoredView | None = None  # the view of the map since the last integrate (read several times a step)

    def reset(self) -> None:
        super().reset()
        self.segment_tracker.reset()
        self._votes.clear()
        self._created_pose.clear()
        self._gt_pose.clear()
        self._placed.clear()
        self._scored = None

    def integrate(self, frame: Frame, objects: dict[int, ObjectState], segments: np.ndarray | None = None) -> dict:
        """Integrate one frame under the ids of its ``segments`` (int (H, W), 0: no object).

        ``frame.instance`` and ``objects`` are the ground truth: read for :meth:`scored` only."""
        if segments is None:
            raise ValueError("SegmentingMapper.integrate needs the frame's predicted segments")
        self._scored = None
        c = self.config
        depth = frame.depth_m
        valid = (depth > c.depth_min_m) & (depth < c.depth_max_m)
        segs = np.where(valid, np.asarray(segments, np.int64), 0)
        ids = self.segment_tracker.track(segs, depth, frame.K, frame.T_world_cam, self.frame_index, valid)
        bg = self.segment_tracker.background_id
        states = {bg: ObjectState(np.eye(4), "background")}
        for tid in np.unique(ids):
            if tid > bg:
                states[int(tid)] = ObjectState(np.eye(4), "object")
        self._vote(ids, frame.instance, objects)
        return super().integrate(Frame(frame.rgb, depth, ids, frame.K, frame.T_world_cam), states)

    def _vote(self, ids: np.ndarray, gt: np.ndarray, objects: dict[int, ObjectState]) -> None:
        for gid, st in objects.items():
            self._gt_pose[int(gid)] = st.T_world_obj
        bg = self.segment_tracker.background_id
        mine = ids > bg
        if not mine.any():
            return
        pair = ids[mine].astype(np.int64) << 32 | gt[mine].astype(np.int64)  # one key per (submap, gt id)
        uniq, counts = np.unique(pair, return_counts=True)
        for key, n in zip(uniq.tolist(), counts.tolist()):
            sid, gid = key >> 32, key & 0xFFFFFFFF
            if gid == 0:
                continue
            v = self._votes.setdefault(sid, {})
            v[gid] = v.get(gid, 0) + n
            if (sid, gid) not in self._created_pose and gid in objects:
                self._created_pose[(sid, gid)] = np.array(objects[gid].T_world_obj, np.float64)

    def owners(self) -> dict[int, tuple[int, int]]:
        """Submap id -> (the ground-truth id it holds most pixels of, those pixels)."""
        out = {}
        for sid, v in self._votes.items():
            gid = max(v, key=v.get)
            out[sid] = (gid, v[gid])
        return out

    def scored(self) -> "ScoredView":
        """The map as the ground-truth ids see it (module docstring), for the completeness metrics; one
        view per integrated frame (the transform, the completeness scorer and the evaluation read it)."""
        if self._scored is not None:
            return self._scored
        best: dict[int, tuple[int, int]] = {}  # gt id -> (pixels, submap id)
        for sid, (gid, n) in self.owners().items():
            if sid in self.submaps and (gid not in best or n > best[gid][0]):
                best[gid] = (n, sid)
        placed = {}
        for gid, (_, sid) in best.items():
            T_then = self._created_pose.get((sid, gid))
            T_now = self._gt_pose.get(gid)
            T = np.eye(4) if T_then is None or T_now is None else T_now @ np.linalg.inv(T_then)
            view = self._placed.get(gid)
            if view is None or view._submap is not self.submaps[sid]:
                view = self._placed[gid] = _PlacedSubmap(self.submaps[sid], T)
            view.T_world_submap = T
            placed[gid] = view
        self._scored = ScoredView(self.config, placed, self.submaps_per_object())
        return self._scored

    def submaps_per_object(self) -> dict[int, int]:
        """Ground-truth id -> how many submaps it is the main object of (above 1: split)."""
        out: dict[int, int] = {}
        for sid, (gid, _) in self.owners().items():
            if sid in self.submaps:
                out[gid] = out.get(gid, 0) + 1
        return out


class _PlacedSubmap:
    """A submap read through another pose (``T_world_submap``); everything else is the submap's."""

    def __init__(self, submap: Submap, T_world_submap: np.ndarray) -> None:
        self._submap = submap
        self.T_world_submap = T_world_submap

    def __getattr__(self, name: str):
        return getattr(self._submap, name)


class _ScoredSubmaps:
    def __init__(self, placed: dict[int, _PlacedSubmap]) -> None:
        self._placed = placed

    def get(self, id: int, default=None):
        return self._placed.get(int(id), default)

    def __getitem__(self, id: int):
        return self._placed[int(id)]

    def __contains__(self, id: object) -> bool:
        return id in self._placed

    def __iter__(self) -> Iterator[_PlacedSubmap]:
        return iter(self._placed.values())

    def __len__(self) -> int:
        return len(self._placed)


class ScoredView:
    """A :class:`SegmentingMapper`'s map under ground-truth ids: what the metrics read of a mapper
    (``config``, ``submaps.get(id)``, ``observed_voxels(id)``); ``split`` is
    :meth:`SegmentingMapper.submaps_per_object`."""

    def __init__(self, config: MappingConfig, placed: dict[int, _PlacedSubmap], split: dict[int, int]) -> None:
        self.config = config
        self.submaps = _ScoredSubmaps(placed)
        self.split = split

    def observed_voxels(self, id: int) -> int:
        sm = self.submaps.get(id)
        return 0 if sm is None else int(sm.observed_voxels)
