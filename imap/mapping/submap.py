"""Submaps: one TSDF per object instance (a slot of a shared :class:`~imap.mapping.store.BlockStore`),
their change states, and the collection the mapper's stages share.

Observed voxels (the quantity behind ``voxel_gain`` rewards) are defined exactly as:
    a voxel is *observed* once one depth measurement updated it (its weight grew, so weight > 0)
    with a truncated sdf of ``|sdf| < observed_band_voxels * voxel_size`` (default: one voxel), i.e.
    a measured surface passed within one voxel of it. The sdf is Open3D's projective one (depth of
    the pixel the voxel projects to minus the voxel's depth along the camera axis), so oblique views
    see a thinner band. Each measurement is tested, not the running mean: a mean near zero that only
    comes from views disagreeing (in front of a surface in one view, behind another one in the next,
    typical just beyond an object's edges) does not count. The flag is sticky, stored per voxel in
    the grid (attribute ``"observed"``) and never cleared: ``observed_voxels`` never decreases and
    counts each voxel at most once. Allocated blocks and free space in front of a surface are *not*
    counted. :meth:`Submap.surface_voxel_count` counts the voxels whose *fused* sdf is in the band.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Iterator

import numpy as np
import open3d as o3d

from imap.mapping.store import BlockStore

if TYPE_CHECKING:
    from imap.mapping.config import MappingConfig
    from imap.mapping.freespace import FreeSpaceGrid


class ChangeState(str, enum.Enum):
    """Per-frame change state of a submap (names as in panoptic_mapping).

    ``kNew``: created in this frame. ``kMatched``: its id was seen (and integrated) in this frame.
    ``kUnobserved``: not seen in this frame, no evidence against it, seen in fewer than
    ``persistent_after`` frames. ``kPersistent``: not seen in this frame, no evidence against it, and
    established (seen in ``>= persistent_after`` frames). ``kAbsent``: not seen although its surface
    should be visible: the frame sees free space or another object where it was (moved or removed).

    Examples:
        >>> ChangeState("kAbsent") is ChangeState.ABSENT, ChangeState.MATCHED.value
        (True, 'kMatched')
    """

    NEW = "kNew"
    MATCHED = "kMatched"
    UNOBSERVED = "kUnobserved"
    ABSENT = "kAbsent"
    PERSISTENT = "kPersistent"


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


class Submap:
    """The TSDF of one instance id: a slot of a :class:`~imap.mapping.store.BlockStore`.

    The grid lives in the submap frame; ``T_world_submap`` places it in the world (the object's
    current pose in object mode, identity in world mode). Integration goes through
    :class:`~imap.mapping.integrator.TsdfIntegrator`, which batches all submaps of a store.

    Args:
        id: instance id (segmentation id) the submap belongs to.
        kind: ``"object"``, ``"part"`` or ``"background"``.
        store: the block store to take a slot from; ``None`` creates a private one from
            ``store_kwargs`` (see :class:`~imap.mapping.store.BlockStore`).

    Examples:
        >>> sm = Submap(7, "object", voxel_size=0.02)
        >>> sm.observed_voxels, sm.num_blocks, sm.voxel_size
        (0, 0, 0.02)
    """

    def __init__(self, id: int, kind: str, store: BlockStore | None = None, **store_kwargs) -> None:
        self.id = int(id)
        self.kind = kind
        self.store = store if store is not None else BlockStore(**store_kwargs)
        self.slot = self.store.acquire_slot()
        self.offset = self.store.slot_offset(self.slot)  # block-key offset in the store
        self.offset_m = self.offset * self.store.block_size  # the same in metres

        self.T_world_submap = np.eye(4)
        self.observed_voxels = 0
        self.num_blocks = 0
        self.updates = 0  # frames integrated into this submap (its TSDF changed)
        self.change_state = ChangeState.NEW
        self.created_frame = -1
        self.last_seen_frame = -1
        self.seen_frames = 0
        self.missed_frames = 0
        self.is_active = True
        self._change_points: np.ndarray | None = None  # observed points (submap frame) for change detection
        self._change_points_count = -1  # observed_voxels when _change_points was taken
        self.change_sphere = (np.zeros(3), 0.0)  # bounding sphere (submap frame) of _change_points

    # ------------------------------------------------------------ geometry
    @property
    def voxel_size(self) -> float:
        return self.store.voxel_size

    @property
    def block_resolution(self) -> int:
        return self.store.block_resolution

    @property
    def block_size(self) -> float:
        return self.store.block_size

    @property
    def truncation_voxels(self) -> float:
        return self.store.truncation_voxels

    @property
    def sdf_trunc(self) -> float:
        """Truncation distance in metres."""
        return self.store.truncation_voxels * self.store.voxel_size

    @property
    def integrate_color(self) -> bool:
        return self.store.integrate_color

    @property
    def memory_bytes(self) -> int:
        """Bytes used by this submap's blocks (its share of the store; see ``store.memory_bytes``)."""
        return int(self.num_blocks * self.store.bytes_per_block)

    # ------------------------------------------------------------- queries
    def observed_points(self) -> np.ndarray:
        """(N, 3) float32 positions (submap frame) of all observed voxels (sticky flag set)."""
        buf, keys = self.store.slot_blocks(self.slot)
        if buf.size == 0:
            return np.empty((0, 3), np.float32)
        flat = np.flatnonzero(np.take(self.store.observed, buf, axis=0))
        r3 = self.block_resolution**3
        return self.store.voxel_positions(keys, flat // r3, flat % r3)

    def surface_voxel_count(self) -> int:
        """Voxels whose *fused* sdf is currently within the observed band with weight > 0 (not sticky)."""
        buf, _ = self.store.slot_blocks(self.slot)
        if buf.size == 0:
            return 0
        w, t = self.store.weight[buf], self.store.tsdf[buf]
        return int(np.count_nonzero((w > 0.0) & (np.abs(t) < self.store.band)))

    def measured_voxel_count(self) -> int:
        """Voxels with weight > 0 (including free space in front of the surface inside blocks)."""
        buf, _ = self.store.slot_blocks(self.slot)
        return int(np.count_nonzero(self.store.weight[buf] > 0)) if buf.size else 0

    def _in_slot(self, stored_positions: np.ndarray) -> np.ndarray:
        keys = np.floor(stored_positions / self.block_size).astype(np.int64)
        return self.store.slot_of(keys) == self.slot

    def surface_points(self, weight_threshold: float = 0.5) -> np.ndarray:
        """(N, 3) float32 iso-surface (zero-crossing) points in the submap frame."""
        if self.num_blocks == 0:
            return np.empty((0, 3), np.float32)
        p = self.store.slot_points(self.slot, weight_threshold)  # one extraction per store and version
        return (p - self.offset_m).astype(np.float32)

    def extract_mesh(
        self,
        weight_threshold: float = 0.5,
        color: str = "fused",
        palette_rgb: tuple[float, float, float] | None = None,
        in_world: bool = True,
        store_mesh: o3d.t.geometry.TriangleMesh | None = None,
    ) -> o3d.geometry.TriangleMesh:
        """Marching-cubes mesh of the submap (legacy Open3D mesh).

        Args:
            weight_threshold: voxels need weight > this (Open3D compares strictly).
            color: ``"fused"`` (the fused RGB; falls back to the palette without a colour channel) or
                ``"palette"`` (one colour per id, :func:`palette_color`).
            palette_rgb: override of the palette colour.
            in_world: transform vertices by ``T_world_submap`` (else keep the submap frame).
            store_mesh: the store's whole mesh, when the caller extracts it once for many submaps.
        """
        legacy = o3d.geometry.TriangleMesh()
        if self.num_blocks == 0:
            return legacy
        if store_mesh is None:  # the store's mesh, split per slot once per store version
            V, tri, colors = self.store.slot_mesh(self.slot, weight_threshold)
        else:
            if store_mesh.vertex.positions.shape[0] == 0:
                return legacy
            V = store_mesh.vertex.positions.numpy()
            F = store_mesh.triangle.indices.numpy()
            keep = self._in_slot(V)
            tri = F[keep[F[:, 0]]]
            used = np.unique(tri)
            remap = np.full(V.shape[0], -1, np.int64)
            remap[used] = np.arange(used.shape[0])
            V, tri = V[used], remap[tri]
            colors = store_mesh.vertex.colors.numpy()[used] if "colors" in store_mesh.vertex else None
        if tri.shape[0] == 0:
            return legacy
        Vs = V.astype(np.float64) - self.offset_m
        if in_world:
            Vs = Vs @ self.T_world_submap[:3, :3].T + self.T_world_submap[:3, 3]
        legacy.vertices = o3d.utility.Vector3dVector(Vs)
        legacy.triangles = o3d.utility.Vector3iVector(tri.astype(np.int32))
        if color == "fused" and self.integrate_color and colors is not None:
            C = np.clip(colors.astype(np.float64), 0.0, 1.0)
        else:
            rgb = palette_rgb if palette_rgb is not None else palette_color(self.id)
            C = np.tile(np.asarray(rgb, np.float64), (Vs.shape[0], 1))
        legacy.vertex_colors = o3d.utility.Vector3dVector(C)
        legacy.compute_vertex_normals()
        return legacy

    def mesh_arrays(self, weight_threshold: float = 0.5) -> dict[str, np.ndarray] | None:
        """The submap's marching-cubes mesh as compact arrays in the submap frame (for recordings):
        ``{"vertices": (N, 3) float32, "triangles": (M, 3) uint32, "normals": (N, 3) float32 (unit,
        area-weighted), "colors": (N, 3) uint8 fused colour or absent}``; None when empty."""
        if self.num_blocks == 0:
            return None
        V, tri, colors = self.store.slot_mesh(self.slot, weight_threshold)
        if tri.shape[0] == 0:
            return None
        V = (V.astype(np.float64) - self.offset_m).astype(np.float32)
        a, b, c = V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]
        fn = np.cross(b - a, c - a)  # area-weighted face normals
        n = np.stack([np.bincount(tri.ravel(), weights=np.repeat(fn[:, k], 3), minlength=V.shape[0])
                      for k in range(3)], axis=1)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        out = {"vertices": V, "triangles": tri.astype(np.uint32), "normals": n.astype(np.float32)}
        if colors is not None:
            out["colors"] = (np.clip(colors, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        return out

    def change_points(self, max_points: int, rng: np.random.Generator) -> np.ndarray:
        """A cached random subset (<= ``max_points``) of observed points, refreshed when the count grew."""
        if self._change_points is None or self._change_points_count != self.observed_voxels:
            pts = self.observed_points()
            if pts.shape[0] > max_points:
                pts = pts[rng.choice(pts.shape[0], max_points, replace=False)]
            self._change_points = pts
            self._change_points_count = self.observed_voxels
            if pts.shape[0]:
                centre = pts.mean(axis=0).astype(np.float64)
                self.change_sphere = (centre, float(np.sqrt(((pts - centre) ** 2).sum(axis=1).max())) + self.voxel_size)
        return self._change_points

    def __repr__(self) -> str:
        return (
            f"Submap(id={self.id}, kind={self.kind!r}, voxel={self.voxel_size}, blocks={self.num_blocks}, "
            f"observed={self.observed_voxels}, state={self.change_state.value})"
        )


class SubmapCollection:
    """The shared state of the mapper's stages: submaps by instance id, their block stores (one per
    voxel class, reused after :meth:`clear`), and the free-space grid.

    Examples:
        >>> col = SubmapCollection()
        >>> sm = col.add(Submap(3, "object", voxel_size=0.02))
        >>> 3 in col, len(col)
        (True, 1)
    """

    def __init__(self) -> None:
        self._submaps: dict[int, Submap] = {}
        self.stores: dict[str, BlockStore] = {}
        self.free_space: FreeSpaceGrid | None = None

    def store(self, kind: str, config: "MappingConfig") -> BlockStore:
        """The block store of ``kind``'s voxel class (objects and parts share one), created on demand."""
        cls = config.voxel_class(kind)
        if cls not in self.stores:
            self.stores[cls] = BlockStore(
                config.voxel_size(cls),
                truncation_voxels=config.truncation_voxels,
                block_resolution=config.resolution(cls),
                block_count=config.block_count(cls),
                integrate_color=config.integrate_color,
                observed_band_voxels=config.observed_band_voxels,
                behind_truncation_voxels=config.behind_truncation_voxels,
                device=config.device,
            )
        return self.stores[cls]

    def add(self, submap: Submap) -> Submap:
        """Register ``submap`` under its id (``ValueError`` if the id exists)."""
        if submap.id in self._submaps:
            raise ValueError(f"a submap for id {submap.id} exists already")
        self._submaps[submap.id] = submap
        return submap

    def get(self, id: int) -> Submap | None:
        """The submap of ``id`` or ``None``."""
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
        """Drop all submaps and the free-space grid; empty the stores but keep their memory."""
        self._submaps.clear()
        for store in self.stores.values():
            store.clear()
        self.free_space = None

    @property
    def memory_bytes(self) -> int:
        """Bytes preallocated by all block stores and the free-space grid."""
        n = sum(s.memory_bytes for s in self.stores.values())
        return n + (self.free_space.memory_bytes if self.free_space is not None else 0)
