"""Submaps: one sparse TSDF (Open3D tensor ``VoxelBlockGrid``) per object instance, plus the
collection the mapper's stages share.

Voxel positions follow Open3D: voxel ``(i, j, k)`` of the grid sits at ``(i, j, k) * voxel_size`` in
the submap frame (no half-voxel offset); block ``(bx, by, bz)`` holds voxels
``(bx, by, bz) * block_resolution + [0, block_resolution)``.

Observed voxels (the quantity behind ``voxel_gain`` rewards) are defined exactly as:
    a voxel is *observed* once, after some integration, it has ``weight > 0`` **and**
    ``|sdf| < observed_band_voxels * voxel_size`` (default: within one voxel of the fused surface).
    The flag is sticky: it is stored per voxel in the grid (attribute ``"observed"``) and never
    cleared, so ``observed_voxels`` never decreases and a voxel is counted at most once, even if later
    measurements move its fused sdf out of the band. Allocated blocks and free-space voxels in front
    of a surface are *not* counted. :meth:`Submap.surface_voxel_count` gives the non-sticky count.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Iterator

import numpy as np
import open3d as o3d
import open3d.core as o3c

if TYPE_CHECKING:
    from imap.mapping.freespace import FreeSpaceGrid

_KEY_OFFSET = 1 << 20  # block keys are packed into int64 as 3 x 21 bits
_KEY_MASK = (1 << 21) - 1


class ChangeState(str, enum.Enum):
    """Per-frame change state of a submap (names as in panoptic_mapping).

    ``kNew``: created in this frame. ``kMatched``: its id was seen (and integrated) in this frame.
    ``kUnobserved``: not seen in this frame, no evidence against it, seen in fewer than
    ``persistent_after`` frames. ``kPersistent``: not seen in this frame, no evidence against it, and
    established (seen in ``>= persistent_after`` frames). ``kAbsent``: not seen although its surface
    should be visible: the frame sees free space or another object where it was (moved or removed).
    """

    NEW = "kNew"
    MATCHED = "kMatched"
    UNOBSERVED = "kUnobserved"
    ABSENT = "kAbsent"
    PERSISTENT = "kPersistent"


def pack_keys(keys: np.ndarray) -> np.ndarray:
    """(N, 3) integer block keys -> (N,) int64 (each coordinate in [-2**20, 2**20))."""
    k = keys.astype(np.int64) + _KEY_OFFSET
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def unpack_keys(packed: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_keys`: (N,) int64 -> (N, 3) int32."""
    out = np.empty((packed.shape[0], 3), np.int32)
    out[:, 0] = (packed >> 42) - _KEY_OFFSET
    out[:, 1] = ((packed >> 21) & _KEY_MASK) - _KEY_OFFSET
    out[:, 2] = (packed & _KEY_MASK) - _KEY_OFFSET
    return out


def unique_keys(keys: np.ndarray) -> np.ndarray:
    """Unique columns of (3, N) integer ``keys`` as (M, 3) int32 rows (order unspecified).

    Uses a dense occupancy array over the keys' bounding box when it is small (the usual case: one
    frame's blocks span a few dozen blocks per axis), which is several times faster than sorting.
    Column-major input because numpy's reductions over the short axis of (N, 3) arrays are slow.
    """
    if keys.shape[1] == 0:
        return np.empty((0, 3), np.int32)
    keys = keys.astype(np.int64)
    lo = keys.min(axis=1)
    ext = keys.max(axis=1) - lo + 1
    n = int(ext[0] * ext[1] * ext[2])
    if n <= 1 << 22:
        flat = ((keys[0] - lo[0]) * ext[1] + (keys[1] - lo[1])) * ext[2] + (keys[2] - lo[2])
        occupied = np.zeros(n, bool)
        occupied[flat] = True
        idx = np.flatnonzero(occupied)
        out = np.empty((idx.shape[0], 3), np.int32)
        out[:, 2] = idx % ext[2] + lo[2]
        rest = idx // ext[2]
        out[:, 1] = rest % ext[1] + lo[1]
        out[:, 0] = rest // ext[1] + lo[0]
        return out
    packed = np.sort(pack_keys(keys.T))
    return unpack_keys(packed[np.concatenate([[True], packed[1:] != packed[:-1]])])


def blocks_near_surface(points: np.ndarray, origin: np.ndarray, radius: float, block_size: float) -> np.ndarray:
    """Unique (M, 3) int32 keys of the blocks that the TSDF band of each measured point touches.

    For every point the ray segment ``[p - radius * ray, p + radius * ray]`` (``ray`` = unit direction
    from ``origin``, the camera centre, to ``p``) is sampled at its two ends and its middle: the
    voxels a measurement updates within the truncation band lie on its own pixel's segment, so this
    is (up to corner clips of a block) the exact set, and thinner than a cube around each point.
    Requires ``radius`` below the block size, which holds for truncation < block_resolution voxels.

    Args:
        points: (3, N) float32 points (column-major), submap frame.
        origin: (3,) camera centre in the submap frame.
    """
    if points.shape[1] == 0:
        return np.empty((0, 3), np.int32)
    ray = points - origin.astype(points.dtype)[:, None]
    ray *= radius / np.maximum(np.sqrt((ray * ray).sum(axis=0)), 1e-9)
    inv = np.float32(1.0 / block_size)
    samples = np.concatenate([points - ray, points, points + ray], axis=1)
    samples *= inv
    return unique_keys(np.floor(samples).astype(np.int32))


class Submap:
    """One TSDF volume (Open3D tensor ``VoxelBlockGrid``) for one instance id.

    The grid stores ``tsdf`` (sdf / truncation, clamped to [-1, 1]), ``weight`` (number of
    measurements), optionally ``color`` (fused RGB in [0, 1]) and the sticky ``observed`` flag (see
    the module docstring for the exact definition). The grid lives in the submap frame;
    ``T_world_submap`` places it in the world (the object's current pose in object mode, identity
    in world mode).

    Args:
        id: instance id (segmentation id) the submap belongs to.
        kind: ``"object"``, ``"part"`` or ``"background"``.
        voxel_size: voxel edge in metres.
        truncation_voxels: truncation distance in voxels.
        block_resolution: voxels per block edge.
        block_count: initial block capacity (grows by doubling).
        integrate_color: keep a fused colour channel.
        observed_band_voxels: the |sdf| band (in voxels) of the observed definition.
        device: Open3D device string (CPU only: the accounting reads the buffers as numpy views).

    Examples:
        >>> sm = Submap(7, "object", voxel_size=0.02)
        >>> sm.observed_voxels, sm.num_blocks
        (0, 0)
        >>> sm.memory_bytes > 0
        True
    """

    def __init__(
        self,
        id: int,
        kind: str,
        voxel_size: float,
        truncation_voxels: float = 3.0,
        block_resolution: int = 8,
        block_count: int = 256,
        integrate_color: bool = True,
        observed_band_voxels: float = 1.0,
        device: str = "CPU:0",
    ) -> None:
        self.id = int(id)
        self.kind = kind
        self.voxel_size = float(voxel_size)
        self.truncation_voxels = float(truncation_voxels)
        self.sdf_trunc = self.truncation_voxels * self.voxel_size
        self.block_resolution = int(block_resolution)
        self.block_size = self.voxel_size * self.block_resolution
        self.integrate_color = bool(integrate_color)
        self._band = float(observed_band_voxels) / self.truncation_voxels  # in tsdf units
        self._device = o3c.Device(device)
        if self._device.get_type() != o3c.Device.DeviceType.CPU:
            raise ValueError(f"Submap supports only CPU devices, got {device!r}")
        names = ["tsdf", "weight"] + (["color"] if integrate_color else []) + ["observed"]
        dtypes = [o3c.float32, o3c.float32] + ([o3c.float32] if integrate_color else []) + [o3c.uint8]
        channels = [[1], [1]] + ([[3]] if integrate_color else []) + [[1]]
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            names, dtypes, channels, self.voxel_size, self.block_resolution, int(block_count), self._device
        )
        self._hashmap = self.grid.hashmap()
        self._refresh_views()
        self._zero_free_slots()

        self.T_world_submap = np.eye(4)
        self.observed_voxels = 0
        self.change_state = ChangeState.NEW
        self.created_frame = -1
        self.last_seen_frame = -1
        self.seen_frames = 0
        self.missed_frames = 0
        self.is_active = True
        self._change_points: np.ndarray | None = None  # observed points (submap frame) for change detection
        self._change_points_count = -1  # observed_voxels when _change_points was taken

    # ------------------------------------------------------------------ buffers
    def _refresh_views(self) -> None:
        """Numpy views (no copy) of the hash map's value buffers; redone after every rehash."""
        self._capacity = self._hashmap.capacity()
        r3 = self.block_resolution**3
        self._tsdf = self.grid.attribute("tsdf").numpy().reshape(self._capacity, r3)
        self._weight = self.grid.attribute("weight").numpy().reshape(self._capacity, r3)
        self._observed = self.grid.attribute("observed").numpy().reshape(self._capacity, r3)
        self._color = (
            self.grid.attribute("color").numpy().reshape(self._capacity, r3, 3) if self.integrate_color else None
        )

    @property
    def num_blocks(self) -> int:
        """Number of allocated blocks."""
        return int(self._hashmap.size())

    @property
    def capacity(self) -> int:
        """Block capacity of the preallocated buffers."""
        return int(self._hashmap.capacity())

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the grid's preallocated key and value buffers (capacity, not usage)."""
        n = self._tsdf.nbytes + self._weight.nbytes + self._observed.nbytes
        if self._color is not None:
            n += self._color.nbytes
        return int(n + self._capacity * 3 * 4)

    def _zero_free_slots(self) -> None:
        """Zero every buffer slot that holds no block.

        Open3D's activation does not initialise the values of new blocks (they hold whatever the
        allocator returned). Blocks are never erased here, so keeping all free slots zeroed (at
        construction and after each rehash) makes every newly activated block start empty.
        """
        free = np.ones(self._capacity, bool)
        free[self._active()] = False
        for buf in (self._tsdf, self._weight, self._observed, self._color):
            if buf is not None:
                buf[free] = 0

    def reserve(self, extra_blocks: int) -> None:
        """Make room for ``extra_blocks`` more blocks (doubling), so Open3D never rehashes on its own."""
        need = self._hashmap.size() + extra_blocks
        if need > self._capacity:
            self._hashmap.reserve(max(2 * self._capacity, need))
            self._refresh_views()
            self._zero_free_slots()

    # -------------------------------------------------------------- integration
    def integrate(
        self,
        block_keys: np.ndarray,
        depth_image: o3d.t.geometry.Image,
        color_image: o3d.t.geometry.Image | None,
        K: o3c.Tensor,
        T_cam_submap: np.ndarray,
        depth_max: float,
    ) -> int:
        """Fuse one (masked) depth image into the blocks ``block_keys``; return newly observed voxels.

        Args:
            block_keys: unique (M, 3) int32 block keys to update (see :func:`blocks_near_surface`).
            depth_image: (H, W, 1) float32 metres; 0 where this submap has no measurement.
            color_image: (H, W, 3) float32 in [0, 1], or ``None`` (ignored without a colour channel).
            K: (3, 3) float64 intrinsics tensor.
            T_cam_submap: (4, 4) float64 submap-to-camera transform (Open3D's "extrinsic").
            depth_max: depths beyond this are ignored.
        """
        if block_keys.shape[0] == 0:
            return 0
        self.reserve(block_keys.shape[0])
        keys_t = o3c.Tensor.from_numpy(np.ascontiguousarray(block_keys, dtype=np.int32))
        extrinsic = o3c.Tensor.from_numpy(np.ascontiguousarray(T_cam_submap, dtype=np.float64))
        if self.integrate_color and color_image is not None:
            self.grid.integrate(keys_t, depth_image, color_image, K, extrinsic, 1.0, depth_max,
                                self.truncation_voxels)
        else:
            self.grid.integrate(keys_t, depth_image, K, extrinsic, 1.0, depth_max, self.truncation_voxels)
        if self._hashmap.capacity() != self._capacity:  # pragma: no cover - prevented by reserve()
            raise RuntimeError("Open3D grew the block hash map unexpectedly; new blocks may hold garbage")
        buf, _ = self._hashmap.find(keys_t)
        return self._update_observed(buf.numpy())

    def _is_observed(self, tsdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
        return (weight > 0.0) & (np.abs(tsdf) < self._band)

    def _update_observed(self, buf: np.ndarray) -> int:
        cond = self._is_observed(self._tsdf[buf], self._weight[buf])
        old = self._observed[buf]
        new = cond & (old == 0)
        n_new = int(np.count_nonzero(new))
        if n_new:
            self._observed[buf] = old | new
            self.observed_voxels += n_new
        return n_new

    # ------------------------------------------------------------------ queries
    def _active(self) -> np.ndarray:
        return self._hashmap.active_buf_indices().numpy().astype(np.int64)

    def _voxel_positions(self, buf: np.ndarray, block_rows: np.ndarray, voxel_idx: np.ndarray) -> np.ndarray:
        r = self.block_resolution
        keys = self._hashmap.key_tensor().numpy()[buf[block_rows]].astype(np.int64)
        local = np.stack([voxel_idx % r, (voxel_idx // r) % r, voxel_idx // (r * r)], axis=1)
        return ((keys * r + local) * self.voxel_size).astype(np.float32)

    def observed_points(self) -> np.ndarray:
        """(N, 3) float32 positions (submap frame) of all observed voxels (sticky flag set)."""
        buf = self._active()
        if buf.size == 0:
            return np.empty((0, 3), np.float32)
        rows, vox = np.nonzero(self._observed[buf])
        return self._voxel_positions(buf, rows, vox)

    def surface_voxel_count(self) -> int:
        """Voxels that *currently* have weight > 0 and |sdf| within the observed band (not sticky)."""
        buf = self._active()
        if buf.size == 0:
            return 0
        return int(np.count_nonzero(self._is_observed(self._tsdf[buf], self._weight[buf])))

    def measured_voxel_count(self) -> int:
        """Voxels with weight > 0 (including free space in front of the surface inside blocks)."""
        buf = self._active()
        return int(np.count_nonzero(self._weight[buf] > 0)) if buf.size else 0

    def surface_points(self, weight_threshold: float = 1.0) -> np.ndarray:
        """(N, 3) float32 iso-surface (zero-crossing) points in the submap frame."""
        if self.num_blocks == 0:
            return np.empty((0, 3), np.float32)
        pcd = self.grid.extract_point_cloud(weight_threshold)
        return pcd.point.positions.numpy().astype(np.float32) if pcd.point.positions.shape[0] else np.empty(
            (0, 3), np.float32
        )

    def extract_mesh(
        self,
        weight_threshold: float = 1.0,
        color: str = "fused",
        palette_rgb: tuple[float, float, float] | None = None,
        in_world: bool = True,
    ) -> o3d.geometry.TriangleMesh:
        """Marching-cubes mesh of the submap (legacy Open3D mesh).

        Args:
            weight_threshold: minimum voxel weight.
            color: ``"fused"`` (the fused RGB; falls back to the palette without a colour channel) or
                ``"palette"`` (one colour per id, :func:`palette_color`).
            palette_rgb: override of the palette colour.
            in_world: transform vertices by ``T_world_submap`` (else keep the submap frame).
        """
        legacy = o3d.geometry.TriangleMesh()
        if self.num_blocks == 0:
            return legacy
        mesh = self.grid.extract_triangle_mesh(weight_threshold)
        if mesh.vertex.positions.shape[0] == 0:
            return legacy
        V = mesh.vertex.positions.numpy().astype(np.float64)
        F = mesh.triangle.indices.numpy().astype(np.int32)
        if in_world:
            V = V @ self.T_world_submap[:3, :3].T + self.T_world_submap[:3, 3]
        legacy.vertices = o3d.utility.Vector3dVector(V)
        legacy.triangles = o3d.utility.Vector3iVector(F)
        if color == "fused" and self.integrate_color and "colors" in mesh.vertex:
            C = np.clip(mesh.vertex.colors.numpy().astype(np.float64), 0.0, 1.0)
        else:
            rgb = palette_rgb if palette_rgb is not None else palette_color(self.id)
            C = np.tile(np.asarray(rgb, np.float64), (V.shape[0], 1))
        legacy.vertex_colors = o3d.utility.Vector3dVector(C)
        legacy.compute_vertex_normals()
        return legacy

    # ------------------------------------------------------- change detection
    def change_points(self, max_points: int, rng: np.random.Generator) -> np.ndarray:
        """A cached random subset (<= ``max_points``) of observed points, refreshed when the count grew."""
        if self._change_points is None or self._change_points_count != self.observed_voxels:
            pts = self.observed_points()
            if pts.shape[0] > max_points:
                pts = pts[rng.choice(pts.shape[0], max_points, replace=False)]
            self._change_points = pts
            self._change_points_count = self.observed_voxels
        return self._change_points

    def __repr__(self) -> str:
        return (
            f"Submap(id={self.id}, kind={self.kind!r}, voxel={self.voxel_size}, blocks={self.num_blocks}, "
            f"observed={self.observed_voxels}, state={self.change_state.value})"
        )


_PALETTE = np.array(
    [
        [0.894, 0.102, 0.110], [0.216, 0.494, 0.722], [0.302, 0.686, 0.290], [0.596, 0.306, 0.639],
        [1.000, 0.498, 0.000], [1.000, 1.000, 0.200], [0.651, 0.337, 0.157], [0.969, 0.506, 0.749],
        [0.600, 0.600, 0.600], [0.102, 0.741, 0.741], [0.737, 0.741, 0.133], [0.090, 0.745, 0.812],
    ]
)


def palette_color(id: int) -> tuple[float, float, float]:
    """A stable RGB colour in [0, 1] for an instance id."""
    return tuple(float(c) for c in _PALETTE[int(id) % len(_PALETTE)])  # type: ignore[return-value]


class SubmapCollection:
    """The shared state of the mapper's stages: submaps by instance id, plus the free-space map.

    Examples:
        >>> col = SubmapCollection()
        >>> sm = col.add(Submap(3, "object", 0.02))
        >>> 3 in col, len(col)
        (True, 1)
    """

    def __init__(self) -> None:
        self._submaps: dict[int, Submap] = {}
        self.free_space: FreeSpaceGrid | None = None

    def add(self, submap: Submap) -> Submap:
        if submap.id in self._submaps:
            raise ValueError(f"a submap for id {submap.id} exists already")
        self._submaps[submap.id] = submap
        return submap

    def get(self, id: int) -> Submap | None:
        return self._submaps.get(int(id))

    def __getitem__(self, id: int) -> Submap:
        try:
            return self._submaps[int(id)]
        except KeyError:
            raise KeyError(f"no submap for id {id}; known ids: {sorted(self._submaps)}") from None

    def __contains__(self, id: object) -> bool:
        return id in self._submaps

    def __iter__(self) -> Iterator[Submap]:
        return iter(self._submaps.values())

    def __len__(self) -> int:
        return len(self._submaps)

    def ids(self, kind: str | None = None) -> list[int]:
        """Ids of all submaps, or of those of ``kind``."""
        return [i for i, s in self._submaps.items() if kind is None or s.kind == kind]

    def clear(self) -> None:
        self._submaps.clear()
        self.free_space = None

    @property
    def memory_bytes(self) -> int:
        """Bytes preallocated by all submaps and the free-space map."""
        n = sum(s.memory_bytes for s in self._submaps.values())
        return n + (self.free_space.memory_bytes if self.free_space is not None else 0)
