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

Blocks are allocated from the back-projected masked points (within the truncation distance of each
point), not with Open3D's depth-image overload, which subsamples pixels and raises "No block is
touched" for small masks.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from imap.mapping.config import MappingConfig
from imap.mapping.freespace import FreeSpaceGrid
from imap.mapping.submap import SubmapCollection, blocks_near_surface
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
        """Fuse the frame; return id -> newly observed voxels (tracked ids only)."""
        c = self.config
        frame = data.frame
        H, W = frame.shape
        self._buffers(H, W)
        K = self._intrinsics(frame.K)
        color_img = None
        if c.integrate_color:
            np.multiply(frame.rgb, np.float32(1.0 / 255.0), out=self._color, casting="unsafe")
            color_img = self._color_img
        depth_src = frame.depth_m.reshape(-1)
        world_mode = c.frame == "world"
        new: dict[int, int] = {}
        for id in data.tracked:
            submap = submaps[id]
            sl = data.segments[id]
            pix = data.pix[sl]
            pts = data.pts_cam[:, sl]
            if world_mode and submap.kind != "background" and c.min_distance_world > 0:
                keep = data.ranges[sl] >= c.min_distance_world
                if np.count_nonzero(keep) < c.min_pixels:
                    new[id] = 0
                    continue
                pix, pts = pix[keep], pts[:, keep]
            T_cam_submap = data.T_cam_world @ submap.T_world_submap
            T_submap_cam = rigid_inverse(T_cam_submap)
            pts_submap = T_submap_cam[:3, :3].astype(np.float32) @ pts + T_submap_cam[:3, 3:].astype(np.float32)
            keys = blocks_near_surface(pts_submap, T_submap_cam[:3, 3], submap.sdf_trunc, submap.block_size)
            self._depth_flat[pix] = depth_src[pix]
            try:
                new[id] = submap.integrate(keys, self._depth_img, color_img, K, T_cam_submap, c.depth_max_m)
            finally:
                self._depth_flat[pix] = 0.0
        data.new_voxels = new
        if c.free_space_voxel_size > 0:
            self._integrate_free_space(data, submaps)
        return new

    def _integrate_free_space(self, data: FrameData, submaps: SubmapCollection) -> int:
        c = self.config
        if submaps.free_space is None:
            submaps.free_space = FreeSpaceGrid(c.free_space_voxel_size)
        frame = data.frame
        s = c.free_space_pixel_stride
        depth = frame.depth_m[s // 2::s, s // 2::s]
        valid = (depth > c.depth_min_m) & (depth < c.depth_max_m)
        vs, us = np.nonzero(valid)
        z = depth[vs, us].astype(np.float64)
        vs, us = vs * s + s // 2, us * s + s // 2
        K = frame.K
        pc = np.stack([(us + 0.5 - K[0, 2]) / K[0, 0] * z, (vs + 0.5 - K[1, 2]) / K[1, 1] * z, z])
        T = frame.T_world_cam
        n = submaps.free_space.integrate(T[:3, 3], T[:3, :3] @ pc + T[:3, 3:])
        data.new_free_voxels = n
        return n
