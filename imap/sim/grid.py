"""The agent's navigation grid: 0.25 m floor cells, free where the agent's disc fits, reachable
where free cells connect to the largest free region.

Computed from free space: the floor footprints of the furniture (oriented rectangles) and the
walls. The agent moves continuously (0.25 m along a heading that is a multiple of 30°), so a move
is allowed when the destination lies in a reachable cell *and* the agent's disc is clear there
(:meth:`NavGrid.is_free`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

NAV_CELL = 0.25  # the navigation grid's cell (m): scripted walkers step cell by cell with move_step = NAV_CELL


@dataclass(frozen=True)
class Footprint:
    """An oriented rectangle on the floor: centre (x, y), yaw, half extents (hx, hy)."""

    x: float
    y: float
    yaw: float
    hx: float
    hy: float

    def distance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Euclidean distance from points to the rectangle (0 inside)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = px - self.x, py - self.y
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        qx = np.maximum(np.abs(lx) - self.hx, 0.0)
        qy = np.maximum(np.abs(ly) - self.hy, 0.0)
        return np.hypot(qx, qy)


class NavGrid:
    """Free and reachable floor cells of a rectangular room.

    Args:
        size: room size (x, y) in metres; the room spans [0, size_x] x [0, size_y].
        footprints: obstacles on the floor.
        cell: cell size (m).
        agent_radius: the agent's disc radius (m).

    Examples:
        >>> g = NavGrid((2.0, 2.0), [Footprint(1.0, 1.0, 0.0, 0.2, 0.2)])
        >>> bool(g.reachable.sum() > 0)
        True
    """

    def __init__(self, size: tuple[float, float], footprints: list[Footprint], cell: float = NAV_CELL,
                 agent_radius: float = 0.2):
        self.size = (float(size[0]), float(size[1]))
        self.footprints = list(footprints)
        self.cell = float(cell)
        self.agent_radius = float(agent_radius)
        self.nx = int(np.floor(self.size[0] / cell + 1e-9))
        self.ny = int(np.floor(self.size[1] / cell + 1e-9))
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        cx, cy = (ix + 0.5) * cell, (iy + 0.5) * cell
        self.free = self._clearance(cx, cy) >= self.agent_radius - 1e-9
        self.reachable = self._largest_component(self.free)
        self.reachable_cells = np.argwhere(self.reachable)  # (N, 2) int (i, j)
        # dense index of each reachable cell, -1 elsewhere (visited-cell bookkeeping)
        self.cell_index = -np.ones((self.nx, self.ny), dtype=np.int64)
        self.cell_index[self.reachable] = np.arange(int(self.reachable.sum()))

    @property
    def num_reachable(self) -> int:
        return int(self.reachable.sum())

    def _clearance(self, px, py) -> np.ndarray:
        d = np.minimum.reduce([px, py, self.size[0] - px, self.size[1] - py])
        for f in self.footprints:
            d = np.minimum(d, f.distance(px, py))
        return d

    @staticmethod
    def _largest_component(free: np.ndarray) -> np.ndarray:
        labels = -np.ones(free.shape, dtype=np.int64)
        best, best_size, label = None, 0, 0
        for start in map(tuple, np.argwhere(free)):
            if labels[start] >= 0:
                continue
            queue, members = deque([start]), []
            labels[start] = label
            while queue:
                i, j = queue.popleft()
                members.append((i, j))
                for ni, nj in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                    if 0 <= ni < free.shape[0] and 0 <= nj < free.shape[1] and free[ni, nj] and labels[ni, nj] < 0:
                        labels[ni, nj] = label
                        queue.append((ni, nj))
            if len(members) > best_size:
                best, best_size = label, len(members)
            label += 1
        return labels == best if best is not None else np.zeros_like(free)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """Integer cell containing the point (may be outside the grid)."""
        return int(np.floor(x / self.cell)), int(np.floor(y / self.cell))

    def cell_center(self, i: int, j: int) -> tuple[float, float]:
        return (i + 0.5) * self.cell, (j + 0.5) * self.cell

    def is_reachable_cell(self, i: int, j: int) -> bool:
        return 0 <= i < self.nx and 0 <= j < self.ny and bool(self.reachable[i, j])

    def is_free(self, x: float, y: float) -> bool:
        """True when the agent may stand at (x, y): a reachable cell, and its disc is clear."""
        i, j = self.cell_of(x, y)
        if not self.is_reachable_cell(i, j):
            return False
        return float(self._clearance(np.array([x]), np.array([y]))[0]) >= self.agent_radius - 1e-9
