"""A coarse, dense, world-frame grid of voxels observed as free space.

Voxel ``(i, j, k)`` covers ``[i, i + 1) * voxel_size`` (and so on) in the world frame. A voxel is
*observed free* once a camera ray passed through it and ended at least one voxel behind it
(sampled every voxel along the rays of every ``stride``-th pixel). The flag is sticky, so the count
never decreases: it measures explored volume, not current emptiness (a voxel an object is later
put into stays counted). The grid grows (with a margin) to hold whatever the camera sees.

This is plain numpy: it was measured ~4x cheaper than a coarse Open3D TSDF for the same purpose,
because it touches only the voxels on the sampled rays.
"""

from __future__ import annotations

import numpy as np


class FreeSpaceGrid:
    """Sticky dense free-space grid (see module docstring).

    Args:
        voxel_size: voxel edge in metres.
        max_cells: refuse to grow beyond this many voxels (bool each).

    Examples:
        >>> g = FreeSpaceGrid(0.1)
        >>> g.integrate(np.zeros(3), np.array([[1.0], [0.0], [0.0]]))  # one ray, 1 m along x
        9
        >>> bool(g.is_free(np.array([[0.55], [0.05], [0.05]]))[0]), g.observed_voxels
        (True, 9)
    """

    def __init__(self, voxel_size: float = 0.1, max_cells: int = 1 << 27) -> None:
        if voxel_size <= 0:
            raise ValueError(f"FreeSpaceGrid.voxel_size must be > 0, got {voxel_size}")
        self.voxel_size = float(voxel_size)
        self.max_cells = int(max_cells)
        self.lo = np.zeros(3, np.int64)  # voxel index of grid cell (0, 0, 0)
        self.grid = np.zeros((0, 0, 0), bool)
        self.observed_voxels = 0

    @property
    def memory_bytes(self) -> int:
        """Bytes of the dense grid."""
        return int(self.grid.nbytes)

    def _ensure(self, lo: np.ndarray, hi: np.ndarray, margin: int = 8) -> None:
        """Grow the grid so that voxel indices ``lo..hi`` (inclusive) fit."""
        shape = np.array(self.grid.shape, np.int64)
        cur_hi = self.lo + shape - 1
        if self.grid.size and (lo >= self.lo).all() and (hi <= cur_hi).all():
            return
        new_lo = np.minimum(self.lo, lo - margin) if self.grid.size else lo - margin
        new_hi = np.maximum(cur_hi, hi + margin) if self.grid.size else hi + margin
        new_shape = new_hi - new_lo + 1
        if int(np.prod(new_shape)) > self.max_cells:
            raise ValueError(
                f"FreeSpaceGrid would need {int(np.prod(new_shape))} cells (> max_cells={self.max_cells}); "
                "use a coarser free_space_voxel_size or a smaller depth_max_m"
            )
        grid = np.zeros(tuple(int(n) for n in new_shape), bool)
        if self.grid.size:
            o = self.lo - new_lo
            grid[o[0]:o[0] + shape[0], o[1]:o[1] + shape[1], o[2]:o[2] + shape[2]] = self.grid
        self.grid, self.lo = grid, new_lo

    def integrate(self, origin: np.ndarray, ends: np.ndarray) -> int:
        """Mark the voxels along the rays ``origin -> ends`` (minus the last voxel) as free.

        Args:
            origin: (3,) ray origin (camera centre), world frame.
            ends: (3, N) measured surface points, world frame.

        Returns:
            Number of voxels observed free for the first time.
        """
        if ends.shape[1] == 0:
            return 0
        vs = self.voxel_size
        inv = 1.0 / vs
        d = ends - origin[:, None]
        length = np.sqrt((d * d).sum(axis=0))
        usable = length - vs  # the voxel at the surface is not free
        if usable.max() <= 0:
            return 0
        # The segments' bounding box bounds all samples: grow the grid once, without reducing samples.
        lo = np.floor(np.minimum(origin, ends.min(axis=1)) * inv).astype(np.int64)
        hi = np.floor(np.maximum(origin, ends.max(axis=1)) * inv).astype(np.int64)
        self._ensure(lo, hi)
        # Samples at (i + 0.5) * voxel_size along each ray while <= usable: k per ray, as flat 1-D
        # arrays (2-D masks and fancy indexing along axis 1 are several times slower).
        k = np.maximum(np.floor(usable * inv - 0.5).astype(np.int64) + 1, 0)
        ray = np.repeat(np.arange(k.shape[0]), k)
        i = np.arange(ray.shape[0]) - np.repeat(np.cumsum(k) - k, k)
        frac = (i + 0.5) * (vs / np.maximum(length, 1e-9))[ray]
        shape = self.grid.shape
        flat = np.zeros(ray.shape[0], np.int64)
        for a in range(3):
            ia = np.floor(origin[a] * inv - self.lo[a] + frac * (d[a] * inv)[ray]).astype(np.int64)
            flat = flat * shape[a] + ia
        g = self.grid.reshape(-1)
        fresh = flat[~g[flat]]
        if fresh.size == 0:
            return 0
        fresh = np.unique(fresh)
        g[fresh] = True
        self.observed_voxels += int(fresh.size)
        return int(fresh.size)

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each world point of (3, N) ``points`` lies in an observed-free voxel."""
        idx = np.floor(points * (1.0 / self.voxel_size)).astype(np.int64) - self.lo[:, None]
        shape = np.array(self.grid.shape)[:, None]
        inside = ((idx >= 0) & (idx < shape)).all(axis=0)
        out = np.zeros(points.shape[1], bool)
        if inside.any():
            i = idx[:, inside]
            out[inside] = self.grid[i[0], i[1], i[2]]
        return out

    def free_points(self) -> np.ndarray:
        """(N, 3) float32 centres of all observed-free voxels (world frame)."""
        idx = np.argwhere(self.grid)
        return ((idx + self.lo + 0.5) * self.voxel_size).astype(np.float32)
