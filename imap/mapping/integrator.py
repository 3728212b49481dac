"""TSDF integration: fuse each tracked id's masked depth (and colour) into its submap.

Per tracked id the depth image is zeroed outside the id's mask, as in panoptic multi-TSDFs: a
submap then receives only rays that end on its own surface. Those rays still write free space
(positive, clamped tsdf) in front of the surface inside the allocated blocks, and occluders are
never fused into the occluded object. The price: rays that pass *beside* an object (ending on the
background) do not carve its submap, so silhouette edges may bleed by up to a pixel footprint.

The extrinsic given to Open3D is ``T_cam_submap = inv(T_world_cam) @ T_world_submap``: in object
mode ``T_world_submap = T_world_obj`` (the submap lives in the object's frame and follows it when it
is carried), in world mode it is the identity and object pixels whose ray range is below
``min_distance_world`` are dropped (the paper's workaround).

Blocks are allocated from the back-projected masked points (the truncation band along each pixel's
ray), not with Open3D's depth-image overload, which subsamples pixels (missing blocks) and raises
"No block is touched" for small masks.

Submaps of one voxel class share a :class:`~imap.mapping.store.BlockStore`: per frame the
bookkeeping (observed flags, asymmetric truncation) is one vectorised pass per store around one
Open3D integration call per submap.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import open3d as o3d
import open3d.core as o3c

from imap.geometry import back_project
from imap.mapping.config import MappingConfig
from imap.mapping.freespace import FreeSpaceGrid
from imap.mapping.store import SLOT_SPAN, blocks_near_surface_batched
from imap.mapping.submap import SubmapCollection
from imap.mapping.tracker import FrameData, rigid_inverse


class TsdfIntegrator:
    """Integrates a prepared frame into every tracked submap and into the free-space grid.

    Reuses one masked-depth buffer and one colour buffer per image size (Open3D images wrap them
    without copying).

    Args:
        config: the mapper configuration.

    Examples:
        >>> from imap.mapping import MappingConfig
        >>> integ = TsdfIntegrator(MappingConfig())
        >>> integ.config.truncation_voxels
        3.0
    """

    def __init__(self, config: MappingConfig) -> None:
        self.config = config
        self._shape: tuple[int, int] | None = None
        self._K_key: bytes | None = None
        self._K: o3c.Tensor | None = None
        self._warned: set[int] = set()
        self.last_ms: dict[str, float] = {}

    def _buffers(self, H: int, W: int) -> None:
        if self._shape == (H, W):
            return
        self._shape = (H, W)
        self._depth = np.zeros((H, W, 1), np.float32)
        self._depth_flat = self._depth.reshape(-1)
        self._depth_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(self._depth))
        self._color = np.zeros((H, W, 3), np.float32)
        self._color_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(self._color))

    def _intrinsics(self, K: np.ndarray) -> o3c.Tensor:
        key = K.tobytes()
        if key != self._K_key:
            self._K = o3c.Tensor(np.ascontiguousarray(K, dtype=np.float64))
            self._K_key = key
        return self._K  # type: ignore[return-value]

    def process(self, data: FrameData, submaps: SubmapCollection) -> dict[int, int]:
        """Fuse the frame; return id -> newly observed voxels (tracked ids only).

        Sub-stage wall times of the call are left in :attr:`last_ms` (``prepare``, ``blocks``,
        ``open3d``, ``bookkeeping``, ``free_space``).
        """
        c = self.config
        t0 = time.perf_counter()
        ms = {"prepare": 0.0, "blocks": 0.0, "open3d": 0.0, "bookkeeping": 0.0, "free_space": 0.0}
        frame = data.frame
        H, W = frame.shape
        self._buffers(H, W)
        K = self._intrinsics(frame.K)
        color_img = None
        if c.integrate_color:
            np.multiply(frame.rgb, np.float32(1.0 / 255.0), out=self._color, casting="unsafe")
            color_img = self._color_img
        depth_src = frame.depth_m.reshape(-1)
        background_due = c.background_every > 0 and data.index % c.background_every == 0
        new: dict[int, int] = {}

        # 1. Per submap: its pixels, their points in the submap frame and its extrinsic.
        jobs = self._submap_jobs(data, submaps, background_due, new)

        # 2. Per store: the blocks of all its submaps at once, one bookkeeping pass, and one Open3D
        #    integration per submap.
        t1 = time.perf_counter()
        ms["prepare"] = (t1 - t0) * 1e3
        for store, items in jobs.items():
            keys, owner, bounds = self._store_blocks(store, items)
            t2 = time.perf_counter()
            ms["blocks"] += (t2 - t1) * 1e3
            bookkeeping = c.background_bookkeeping or items[0][0].kind != "background"
            if bookkeeping:
                keys_t, found, old_w, old_tw = store.begin(keys)
            else:
                keys_t, found = store.begin_plain(keys)
            t3 = time.perf_counter()
            for (submap, pix, _, _, T_cam_submap), lo, hi in zip(items, bounds[:-1].tolist(), bounds[1:].tolist()):
                if hi == lo:
                    continue
                # The stored voxel p + offset_m is seen where the submap's voxel p is.
                extrinsic = T_cam_submap.copy()
                extrinsic[:3, 3] -= T_cam_submap[:3, :3] @ submap.offset_m
                self._depth_flat[pix] = depth_src[pix]
                try:
                    store.integrate(keys_t[lo:hi], self._depth_img, color_img, K, extrinsic, c.depth_max_m)
                finally:
                    self._depth_flat[pix] = 0.0
                submap.updates += 1
            t4 = time.perf_counter()
            if bookkeeping:
                per_block = store.finish(keys_t, old_w, old_tw, found)
                counts = np.bincount(owner, weights=per_block, minlength=len(items)).astype(np.int64)
            else:
                store.finish_plain(keys_t, found)
                counts = np.zeros(len(items), np.int64)
            fresh = np.bincount(owner, weights=~found, minlength=len(items)).astype(np.int64)
            for (submap, *_), n, nb in zip(items, counts.tolist(), fresh.tolist()):
                submap.observed_voxels += n
                submap.num_blocks += nb
                new[submap.id] = n
            t1 = time.perf_counter()
            ms["open3d"] += (t4 - t3) * 1e3  # includes the per-submap depth masking
            ms["bookkeeping"] += (t3 - t2 + t1 - t4) * 1e3
        data.new_voxels = new
        if c.free_space_voxel_size > 0:
            self._integrate_free_space(data, submaps)
            ms["free_space"] = (time.perf_counter() - t1) * 1e3
        self.last_ms = ms
        return new

    def _submap_jobs(self, data: FrameData, submaps: SubmapCollection, background_due: bool, new: dict) -> dict:
        """``{store: [(submap, pix, points in the submap frame (3, n), camera centre, T_cam_submap)]}`` of
        the frame's tracked submaps; those skipped this frame get ``new[id] = 0``."""
        c = self.config
        world_mode = c.frame == "world"
        jobs: dict = {}  # store -> [(submap, pix, points (3, n), camera centre, T_cam_submap)]
        for sid in data.tracked:
            submap = submaps[sid]
            if submap.kind == "background" and not background_due:
                new[sid] = 0
                continue
            sl = data.segments[sid]
            pix = data.pix[sl]
            pts = data.pts_cam[:, sl]
            if world_mode and submap.kind != "background" and c.min_distance_world > 0:
                keep = data.ranges[sl] >= c.min_distance_world
                if np.count_nonzero(keep) < c.min_pixels:
                    new[sid] = 0
                    continue
                pix, pts = pix[keep], pts[:, keep]
            T_cam_submap = data.T_cam_world @ submap.T_world_submap
            T_submap_cam = rigid_inverse(T_cam_submap)
            pts_submap = T_submap_cam[:3, :3].astype(np.float32) @ pts + T_submap_cam[:3, 3:].astype(np.float32)
            jobs.setdefault(submap.store, []).append((submap, pix, pts_submap, T_submap_cam[:3, 3], T_cam_submap))
        return jobs

    def _store_blocks(self, store, items: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The blocks near the surface of all of one store's submaps at once: keys (offset into the
        store's slots), the item each key belongs to, and each item's ``[bounds[i], bounds[i+1])``."""
        keys, bounds = blocks_near_surface_batched(
            np.concatenate([it[2] for it in items], axis=1),
            np.stack([it[3] for it in items], axis=1),
            np.array([it[2].shape[1] for it in items]),
            store.truncation_voxels * store.voxel_size,
            store.block_size,
        )
        owner = np.repeat(np.arange(len(items)), np.diff(bounds))
        inside = (np.abs(keys.astype(np.int64) * 2 + 1) <= SLOT_SPAN).all(axis=1)
        if not inside.all():
            for i in np.unique(owner[~inside]).tolist():
                self._warn_outside(items[i][0])
            keys, owner = keys[inside], owner[inside]
            bounds = np.searchsorted(owner, np.arange(len(items) + 1))
        offsets = np.stack([it[0].offset for it in items]).astype(np.int32)
        keys += offsets[owner]
        return keys, owner, bounds

    def _warn_outside(self, submap) -> None:
        if submap.id not in self._warned:
            self._warned.add(submap.id)
            warnings.warn(
                f"submap {submap.id}: points more than {SLOT_SPAN // 2} blocks "
                f"({SLOT_SPAN // 2 * submap.block_size:.0f} m) from its origin are dropped",
                stacklevel=3,
            )

    def _integrate_free_space(self, data: FrameData, submaps: SubmapCollection) -> int:
        c = self.config
        if submaps.free_space is None:
            submaps.free_space = FreeSpaceGrid(c.free_space_voxel_size)
        frame = data.frame
        H, W = frame.shape
        s = max(1, int(round(np.sqrt(H * W / c.free_space_rays))))
        depth = frame.depth_m[s // 2::s, s // 2::s]
        valid = (depth > c.depth_min_m) & (depth < c.depth_max_m)
        vs, us = np.nonzero(valid)
        z = depth[vs, us].astype(np.float64)
        vs, us = vs * s + s // 2, us * s + s // 2
        K = frame.K
        pc = back_project(K, vs, us, z)
        T = frame.T_world_cam
        n = submaps.free_space.integrate(T[:3, 3], T[:3, :3] @ pc + T[:3, 3:])
        data.new_free_voxels = n
        return n
