"""Block storage: one Open3D tensor ``VoxelBlockGrid`` shared by many submaps.

Each submap owns a *slot*, a disjoint region of the grid's block-key space: its block ``k``
(in its own frame) is stored under the key ``k + slot_offset``. Integration compensates the offset
in the extrinsic, so Open3D's kernel sees each submap where it is. Sharing one grid lets the
per-voxel bookkeeping of all submaps of a frame (observed flags, asymmetric truncation) run as one
vectorised numpy pass instead of one small pass per object, which dominated the per-frame cost.

Voxel positions follow Open3D: voxel ``(i, j, k)`` of a submap sits at ``(i, j, k) * voxel_size``
in the submap frame (no half-voxel offset); block ``b`` holds voxels
``b * block_resolution + [0, block_resolution)``, stored z-major (x fastest).

The per-voxel attributes are ``tsdf`` (sdf / truncation, clamped to [-1, 1]), ``weight`` (number of
measurements), optionally ``color`` (fused RGB in [0, 1]) and ``observed`` (the sticky flag, see
:mod:`imap.mapping.submap`).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

_KEY_OFFSET = 1 << 20  # block keys are packed into int64 as 3 x 21 bits
_KEY_MASK = (1 << 21) - 1

SLOT_SPAN = 512
"""Blocks per slot and axis: a submap's own block keys must lie in ``[-SLOT_SPAN/2, SLOT_SPAN/2)``
(+-20 m at 2 cm voxels and resolution 4, +-51 m at 5 cm)."""
SLOT_GRID = 8
"""Slots per axis of a store (``SLOT_GRID**3`` = 512 submaps per store)."""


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
    frame's blocks span a few dozen blocks per axis), several times faster than sorting.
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
    is (up to corner clips of a block) the exact set, thinner than a cube around each point. Unlike
    Open3D's depth-image overload it uses every pixel (that one subsamples and missed ~45 % of the
    band voxels of a floor at 2 cm). Requires ``radius`` below the block size.

    Args:
        points: (3, N) float32 points (column-major), submap frame.
        origin: (3,) camera centre in the submap frame.
        radius: the truncation distance.
        block_size: block edge in metres.
    """
    if points.shape[1] == 0:
        return np.empty((0, 3), np.int32)
    ray = points - origin.astype(points.dtype)[:, None]
    ray *= radius / np.maximum(np.sqrt((ray * ray).sum(axis=0)), 1e-9)
    samples = np.concatenate([points - ray, points, points + ray], axis=1)
    samples *= np.float32(1.0 / block_size)
    return unique_keys(np.floor(samples).astype(np.int32))


def blocks_near_surface_batched(
    points: np.ndarray, origins: np.ndarray, counts: np.ndarray, radius: float, block_size: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`blocks_near_surface` for several submaps at once (a few dozen numpy calls in total).

    Args:
        points: (3, N) float32 points, each in its own submap's frame, grouped by submap.
        origins: (3, S) camera centres, one per submap, in that submap's frame.
        counts: (S,) number of points of each submap (all > 0).
        radius, block_size: as for :func:`blocks_near_surface`.

    Returns:
        ``(keys, bounds)``: unique (M, 3) int32 block keys grouped by submap, the keys of submap
        ``i`` being ``keys[bounds[i]:bounds[i + 1]]``.
    """
    S = counts.shape[0]
    if S == 1:
        keys = blocks_near_surface(points, origins[:, 0], radius, block_size)
        return keys, np.array([0, keys.shape[0]])
    owner = np.repeat(np.arange(S), counts)
    # Row-wise 1-D gathers: fancy indexing along axis 1 of (3, N) arrays is ~10x slower.
    ray = points - np.stack([origins[a].astype(points.dtype)[owner] for a in range(3)])
    ray *= radius / np.maximum(np.sqrt((ray * ray).sum(axis=0)), 1e-9)
    # (3, N, 3): the three samples of a point stay adjacent, so submaps stay contiguous.
    samples = np.stack([points - ray, points, points + ray], axis=2)
    samples *= np.float32(1.0 / block_size)
    k = np.floor(samples).astype(np.int64).reshape(3, -1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) * 3
    lo = np.minimum.reduceat(k, starts, axis=1)  # (3, S) per-submap bounding boxes
    ext = np.maximum.reduceat(k, starts, axis=1) - lo + 1
    size = ext[0] * ext[1] * ext[2]
    base = np.concatenate([[0], np.cumsum(size)])
    if base[-1] > 1 << 23:  # unusually spread out: one dense pass per submap instead
        per = [blocks_near_surface(points[:, a:b], origins[:, i], radius, block_size)
               for i, (a, b) in enumerate(zip(starts // 3, starts // 3 + counts))]
        return np.concatenate(per), np.concatenate([[0], np.cumsum([len(p) for p in per])])
    o3 = np.repeat(owner, 3)
    e1, e2 = ext[1][o3], ext[2][o3]
    flat = base[o3] + ((k[0] - lo[0][o3]) * e1 + (k[1] - lo[1][o3])) * e2 + (k[2] - lo[2][o3])
    occupied = np.zeros(int(base[-1]), bool)
    occupied[flat] = True
    idx = np.flatnonzero(occupied)
    item = np.searchsorted(base, idx, side="right") - 1
    local = idx - base[item]
    e1, e2 = ext[1][item], ext[2][item]
    out = np.empty((idx.shape[0], 3), np.int32)
    out[:, 2] = local % e2 + lo[2][item]
    rest = local // e2
    out[:, 1] = rest % e1 + lo[1][item]
    out[:, 0] = rest // e1 + lo[0][item]
    bounds = np.searchsorted(item, np.arange(S + 1))
    return out, bounds


def _groups(labels: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``[(label, indices)]`` of an integer array, indices in input order within each label."""
    if labels.shape[0] == 0:
        return []
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    return [(int(labels[idx[0]]), idx) for idx in np.split(order, bounds)]


class BlockStore:
    """A VoxelBlockGrid whose key space is divided into slots, one per submap.

    Args:
        voxel_size: voxel edge in metres.
        truncation_voxels: TSDF truncation in voxels.
        block_resolution: voxels per block edge.
        block_count: initial block capacity (grows by doubling).
        integrate_color: keep a fused colour channel.
        observed_band_voxels: |sdf| band (voxels) of the observed definition.
        behind_truncation_voxels: measurements further behind the surface are reverted;
            ``>= truncation_voxels`` disables it.
        device: Open3D device (CPU only: the bookkeeping reads the buffers as numpy views).

    Examples:
        >>> store = BlockStore(0.02)
        >>> slot = store.acquire_slot()
        >>> store.slot_offset(slot).tolist(), store.size
        ([-2048, -2048, -2048], 0)
    """

    def __init__(
        self,
        voxel_size: float,
        truncation_voxels: float = 3.0,
        block_resolution: int = 4,
        block_count: int = 1024,
        integrate_color: bool = True,
        observed_band_voxels: float = 1.0,
        behind_truncation_voxels: float = 1.5,
        device: str = "CPU:0",
    ) -> None:
        self.voxel_size = float(voxel_size)
        self.truncation_voxels = float(truncation_voxels)
        self.block_resolution = int(block_resolution)
        self.block_size = self.voxel_size * self.block_resolution
        self.integrate_color = bool(integrate_color)
        self.band = float(observed_band_voxels) / self.truncation_voxels  # in tsdf units
        self.behind = float(behind_truncation_voxels) / self.truncation_voxels  # in tsdf units
        dev = o3c.Device(device)
        if dev.get_type() != o3c.Device.DeviceType.CPU:
            raise ValueError(f"BlockStore supports only CPU devices, got {device!r}")
        names = ["tsdf", "weight"] + (["color"] if integrate_color else []) + ["observed"]
        dtypes = [o3c.float32, o3c.float32] + ([o3c.float32] if integrate_color else []) + [o3c.uint8]
        channels = [[1], [1]] + ([[3]] if integrate_color else []) + [[1]]
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            names, dtypes, channels, self.voxel_size, self.block_resolution, int(block_count), dev
        )
        self.hashmap = self.grid.hashmap()
        self.version = 0
        # slot -> chunks of (buffer indices, local keys), appended as blocks are activated; None after
        # a rehash (buffer indices moved): rebuilt from the hash map on the next query
        self._slots: dict[int, list[tuple[np.ndarray, np.ndarray]]] | None = {}
        self._extracted: dict[tuple[str, float], tuple[int, dict]] = {}  # (what, threshold) -> (version, per slot)
        self._refresh_views()
        self.zero_free_slots()
        self._free = list(range(SLOT_GRID**3 - 1, -1, -1))

    # ----------------------------------------------------------------- slots
    def acquire_slot(self) -> int:
        """Reserve a free slot for a new submap."""
        if not self._free:
            raise RuntimeError(f"BlockStore is full ({SLOT_GRID**3} submaps of voxel size {self.voxel_size})")
        return self._free.pop()

    @staticmethod
    def slot_offset(slot: int) -> np.ndarray:
        """(3,) int64 block-key offset of ``slot``."""
        g = np.array([slot % SLOT_GRID, (slot // SLOT_GRID) % SLOT_GRID, slot // SLOT_GRID**2], np.int64)
        return (g - SLOT_GRID // 2) * SLOT_SPAN

    def slot_of(self, keys: np.ndarray) -> np.ndarray:
        """Slot of each (N, 3) stored block key."""
        g = (keys.astype(np.int64) + SLOT_SPAN // 2) // SLOT_SPAN + SLOT_GRID // 2
        return g[:, 0] + SLOT_GRID * (g[:, 1] + SLOT_GRID * g[:, 2])

    def clear(self) -> None:
        """Remove every block and free every slot; keeps the allocated capacity for reuse."""
        self.touch()
        active = self.active()
        if active.size:
            keys = self.hashmap.key_tensor().numpy()[active]
            self.hashmap.erase(o3c.Tensor.from_numpy(np.ascontiguousarray(keys)))
        self._slots = {}
        self.zero_free_slots()
        self._free = list(range(SLOT_GRID**3 - 1, -1, -1))

    # --------------------------------------------------------------- buffers
    def touch(self) -> None:
        """Mark the store as changed: every mutation (activation, integration, bookkeeping, clear,
        rehash) calls it, so the per-version caches of :meth:`slot_blocks`, :meth:`slot_points`
        and :meth:`store_mesh` are never stale."""
        self.version += 1

    def _refresh_views(self) -> None:
        """Numpy views (no copy) of the hash map's value buffers; redone after every rehash."""
        self.capacity = self.hashmap.capacity()
        r3 = self.block_resolution**3
        self.tsdf = self.grid.attribute("tsdf").numpy().reshape(self.capacity, r3)
        self.weight = self.grid.attribute("weight").numpy().reshape(self.capacity, r3)
        self.observed = self.grid.attribute("observed").numpy().reshape(self.capacity, r3)
        self.color = (
            self.grid.attribute("color").numpy().reshape(self.capacity, r3, 3) if self.integrate_color else None
        )

    @property
    def size(self) -> int:
        """Allocated blocks (all slots)."""
        return int(self.hashmap.size())

    @property
    def bytes_per_block(self) -> int:
        """Value and key bytes of one block."""
        return (self.block_resolution**3) * (4 + 4 + 1 + (12 if self.integrate_color else 0)) + 12

    @property
    def memory_bytes(self) -> int:
        """Bytes of the preallocated key and value buffers (capacity, not usage)."""
        return int(self.capacity * self.bytes_per_block)

    def active(self) -> np.ndarray:
        """Buffer indices of all allocated blocks."""
        return self.hashmap.active_buf_indices().numpy().astype(np.int64)

    def zero_free_slots(self) -> None:
        """Zero every buffer slot that holds no block.

        Open3D's activation does not initialise the values of new blocks (they hold whatever the
        allocator returned). Keeping all free slots zeroed (at construction, after each rehash and
        after :meth:`clear`) makes every newly activated block start empty.
        """
        free = np.ones(self.capacity, bool)
        free[self.active()] = False
        for buf in (self.tsdf, self.weight, self.observed, self.color):
            if buf is not None:
                buf[free] = 0

    def reserve(self, extra_blocks: int) -> None:
        """Make room for ``extra_blocks`` more blocks (doubling), so Open3D never rehashes on its own.

        Open3D's activation rehashes (leaving new slots uninitialised) whenever
        ``size + len(keys) > capacity``, counting keys that already exist: pass ``len(keys)``.
        """
        need = self.hashmap.size() + extra_blocks
        if need > self.capacity:
            self.touch()
            self._slots = None
            self.hashmap.reserve(max(2 * self.capacity, need))
            self._refresh_views()
            self.zero_free_slots()

    # ----------------------------------------------------------- integration
    def begin(self, keys: np.ndarray) -> tuple[o3c.Tensor, np.ndarray, np.ndarray, np.ndarray]:
        """Prepare a frame's integration into the unique stored block ``keys`` (M, 3) int32.

        Returns ``(keys_tensor, found, old_weight, old_tsdf_times_weight)`` for :meth:`finish`.
        """
        self.reserve(keys.shape[0])
        keys_t = o3c.Tensor.from_numpy(keys)
        before, found = self.hashmap.find(keys_t)
        before, found = before.numpy(), found.numpy()
        old_w = np.take(self.weight, before, axis=0)  # np.take: ~2x faster than fancy indexing here
        old_tw = np.take(self.tsdf, before, axis=0)
        old_tw *= old_w
        if not found.all():
            old_w[~found] = 0.0
            old_tw[~found] = 0.0
        return keys_t, found, old_w, old_tw

    def begin_plain(self, keys: np.ndarray) -> tuple[o3c.Tensor, np.ndarray]:
        """Like :meth:`begin` for an integration without bookkeeping: ``(keys_tensor, found)``;
        end it with :meth:`finish_plain`."""
        self.reserve(keys.shape[0])
        keys_t = o3c.Tensor.from_numpy(keys)
        return keys_t, self.hashmap.find(keys_t)[1].numpy()

    def finish_plain(self, keys_t: o3c.Tensor, found: np.ndarray) -> None:
        """End an integration begun with :meth:`begin_plain`: index the blocks it activated."""
        if not found.all():
            new = o3c.Tensor.from_numpy(np.ascontiguousarray(keys_t.numpy()[~found]))
            self._index_new(new.numpy(), self.hashmap.find(new)[0].numpy())

    def _index_new(self, keys: np.ndarray, buf: np.ndarray) -> None:
        """Add newly activated blocks (stored ``keys`` (N, 3), buffer indices ``buf``) to the slot index."""
        if self._slots is None or keys.shape[0] == 0:
            return
        keys = keys.astype(np.int64)
        slots = self.slot_of(keys)
        for s, idx in _groups(slots):
            self._slots.setdefault(s, []).append((buf[idx], keys[idx] - self.slot_offset(s)))

    def integrate(self, keys_t: o3c.Tensor, depth: o3d.t.geometry.Image, color: o3d.t.geometry.Image | None,
                  K: o3c.Tensor, extrinsic: np.ndarray, depth_max: float) -> None:
        """One Open3D integration (one submap's masked depth) into the stored blocks ``keys_t``."""
        self.touch()
        E = o3c.Tensor.from_numpy(np.ascontiguousarray(extrinsic, dtype=np.float64))
        if self.integrate_color and color is not None:
            self.grid.integrate(keys_t, depth, color, K, E, 1.0, depth_max, self.truncation_voxels)
        else:
            self.grid.integrate(keys_t, depth, K, E, 1.0, depth_max, self.truncation_voxels)

    def finish(self, keys_t: o3c.Tensor, old_w: np.ndarray, old_tw: np.ndarray,
               found: np.ndarray | None = None) -> np.ndarray:
        """Post-process a frame: asymmetric truncation and observed flags; new observed voxels per block.

        ``found`` (from :meth:`begin`) tells which blocks existed before the frame: the others are
        added to the slot index (without it the index is rebuilt from the hash map on the next query).

        Open3D keeps running means (tsdf_new = (w * tsdf_old + m) / (w + 1), weight + 1), so the
        frame's own truncated sdf is recovered exactly as m = tsdf_new * w_new - tsdf_old * w_old.

        * Asymmetric truncation: updates with m more than ``behind_truncation_voxels`` behind the
          measured surface are reverted (tsdf and weight; the colour keeps the sample, a negligible
          tint). Open3D truncates symmetrically; voxels just beyond an object's edges then get
          "behind" updates from one view and "free" ones from another, whose mean is a false zero
          crossing (off-surface mesh and points).
        * Observed flag: set where this frame's m is within the band, tested on m and not on the
          running mean for the same reason.
        """
        if self.hashmap.capacity() != self.capacity:  # pragma: no cover - prevented by reserve()
            raise RuntimeError("Open3D grew the block hash map unexpectedly; new blocks may hold garbage")
        self.touch()
        buf, _ = self.hashmap.find(keys_t)
        buf = buf.numpy()
        if found is not None and not found.all():
            self._index_new(keys_t.numpy()[~found], buf[~found])
        w = np.take(self.weight, buf, axis=0)
        measured = np.take(self.tsdf, buf, axis=0)
        measured *= w
        measured -= old_tw
        updated = w > old_w  # (a measurement of exactly 0, e.g. a lattice-aligned plane, is real)
        if self.behind < 1.0:
            # Not-updated voxels give exactly 0 here (same float32 product on both sides).
            flat = np.flatnonzero(measured < -self.behind)  # 2-D np.nonzero is ~10x slower
            if flat.size:
                r3 = w.shape[1]
                dst = buf[flat // r3] * r3 + flat % r3
                ow = old_w.reshape(-1)[flat]
                self.weight.reshape(-1)[dst] = ow
                self.tsdf.reshape(-1)[dst] = np.where(ow > 0, old_tw.reshape(-1)[flat] / np.maximum(ow, 1.0), 0.0)
        old = np.take(self.observed, buf, axis=0)
        new = np.abs(measured) < self.band
        new &= updated
        new &= old == 0
        per_block = np.count_nonzero(new, axis=1)
        if per_block.any():
            self.observed[buf] = old | new
        return per_block

    # --------------------------------------------------------------- queries
    def slot_blocks(self, slot: int) -> tuple[np.ndarray, np.ndarray]:
        """(buffer indices, local (N, 3) int64 keys) of the blocks of ``slot``, in activation order.

        Served from an index that the integration keeps up to date (the map manager asks for many
        submaps per frame; scanning the hash map for each was O(submaps x blocks)); a rehash
        invalidates it and the next query rebuilds it in one pass.
        """
        if self._slots is None:
            self._slots = {}
            buf = self.active()
            if buf.size:
                self._index_new(self.hashmap.key_tensor().numpy()[buf], buf)
        chunks = self._slots.get(int(slot))
        if not chunks:
            return np.empty(0, np.int64), np.empty((0, 3), np.int64)
        if len(chunks) > 1:
            chunks[:] = [(np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks]))]
        return chunks[0]

    def _split_by_slot(self, positions: np.ndarray) -> dict[int, np.ndarray]:
        """Row indices of stored ``positions`` (N, 3) per slot, each in input order."""
        if positions.shape[0] == 0:
            return {}
        return dict(_groups(self.slot_of(np.floor(positions / self.block_size).astype(np.int64))))

    def slot_points(self, slot: int, weight_threshold: float) -> np.ndarray:
        """(N, 3) float32 stored positions of the iso-surface points of ``slot`` (Open3D's
        ``extract_point_cloud`` of the whole grid, run once per store version and split by slot)."""
        key = ("points", float(weight_threshold))
        cached = self._extracted.get(key)
        if cached is None or cached[0] != self.version:
            pcd = self.grid.extract_point_cloud(float(weight_threshold))
            p = pcd.point.positions.numpy() if pcd.point.positions.shape[0] else np.empty((0, 3), np.float32)
            cached = (self.version, {s: p[idx] for s, idx in self._split_by_slot(p).items()})
            self._extracted[key] = cached
        got = cached[1].get(int(slot))
        return np.empty((0, 3), np.float32) if got is None else got

    def slot_mesh(self, slot: int, weight_threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(V, F, C)`` of ``slot``'s part of :meth:`store_mesh`: stored vertex positions (N, 3) float32,
        triangles (M, 3) int64 into ``V`` and colours (N, 3) float32 in [0, 1] (None without colour).

        A triangle belongs to the slot of its first vertex (as :meth:`Submap.extract_mesh` always did);
        the whole mesh is split once per store version.
        """
        key = ("slot_mesh", float(weight_threshold))
        cached = self._extracted.get(key)
        if cached is None or cached[0] != self.version:
            mesh = self.store_mesh(weight_threshold)
            per: dict[int, tuple] = {}
            if mesh.vertex.positions.shape[0]:
                V = mesh.vertex.positions.numpy()
                F = mesh.triangle.indices.numpy()
                C = mesh.vertex.colors.numpy() if "colors" in mesh.vertex else None
                vslot = self.slot_of(np.floor(V / self.block_size).astype(np.int64))
                remap = np.full(V.shape[0], -1, np.int64)
                for s, idx in _groups(vslot[F[:, 0]]):
                    tri = F[idx]
                    used = np.unique(tri)
                    remap[used] = np.arange(used.shape[0])
                    per[s] = (V[used], remap[tri], None if C is None else C[used])
            cached = (self.version, per)
            self._extracted[key] = cached
        got = cached[1].get(int(slot))
        if got is None:
            return np.empty((0, 3), np.float32), np.empty((0, 3), np.int64), None
        return got

    def store_mesh(self, weight_threshold: float) -> o3d.t.geometry.TriangleMesh:
        """Open3D's marching-cubes mesh of the whole grid, extracted once per store version."""
        key = ("mesh", float(weight_threshold))
        cached = self._extracted.get(key)
        if cached is None or cached[0] != self.version:
            cached = (self.version, self.grid.extract_triangle_mesh(float(weight_threshold)))
            self._extracted[key] = cached
        return cached[1]

    def voxel_positions(self, local_keys: np.ndarray, block_rows: np.ndarray, voxel_idx: np.ndarray) -> np.ndarray:
        """(N, 3) float32 submap-frame positions of voxels ``voxel_idx`` of blocks ``local_keys[block_rows]``."""
        r = self.block_resolution
        local = np.stack([voxel_idx % r, (voxel_idx // r) % r, voxel_idx // (r * r)], axis=1)
        return ((local_keys[block_rows] * r + local) * self.voxel_size).astype(np.float32)
