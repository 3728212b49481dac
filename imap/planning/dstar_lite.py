"""Incremental shortest paths on a 2D occupancy grid: D* Lite, plus a BFS / Dijkstra reference.

D* Lite (S. Koenig and M. Likhachev, "D* Lite", AAAI 2002; the optimized version, Fig. 4 of the
paper) searches backwards from the goal and keeps two estimates per cell: ``g`` (the cost to the
goal found so far) and ``rhs`` (the one-step lookahead ``min over successors s' of c(s, s') +
g(s')``). Cells with ``g != rhs`` sit in a priority queue. When the agent moves and cells change,
only the cells whose edges changed are re-examined, and the search repairs the old solution
instead of starting again. The key modifier ``k_m`` keeps the keys already queued valid as the
start moves, so the queue is never re-sorted.

Conventions:

* cells are ``(i, j)`` integer indices into the boolean grid ``free[i, j]`` (``True`` = free), the
  same indexing as :class:`imap.sim.grid.NavGrid` (``reachable``, ``cell_of``, ``cell_center``);
* 4-connectivity (the default): moves to the 4 side neighbours, cost 1, Manhattan heuristic. An
  agent moving 0.25 m along a 0/90/180/270 degree heading lands on a neighbouring cell centre;
* 8-connectivity: also diagonal moves, cost sqrt(2) (``DIAGONAL_COST``: sqrt(2) rounded to a
  multiple of 2**-30 so that sums are exact), only when both cells beside the diagonal are free
  (no corner cutting); octile heuristic;
* an edge that touches a blocked cell costs infinity. So a blocked goal or a blocked start gives
  no path (``path() == []``, ``cost_to_goal`` is ``inf``); freeing the cell with
  :meth:`DStarLite.update_cells` brings the path back.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Iterable, Sequence

import numpy as np

INF = math.inf
CONNECTIVITIES = (4, 8)
# sqrt(2) rounded to a multiple of 2**-30 (error < 5e-10). Every cost, heuristic and key is then a
# multiple of 2**-30 and adds up exactly in float64 (below 2**23): paths of equal cost tie exactly,
# which D* Lite's key order and termination test rely on (with plain sqrt(2), rounding noise in the
# first key component can stop the search early with a wrong cost).
DIAGONAL_COST = round(math.sqrt(2.0) * 2**30) / 2**30

# (di, dj) moves; the first four are the side moves, shared by both connectivities
_SIDE_MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))
_DIAGONAL_MOVES = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def _check_grid(free) -> np.ndarray:
    free = np.asarray(free)
    if free.ndim != 2:
        raise ValueError(f"free must be a 2D boolean array [nx, ny], got {free.ndim} dimensions (shape {free.shape})")
    if free.dtype != np.bool_:
        raise ValueError(f"free must have dtype bool (True = free cell), got dtype {free.dtype}")
    if free.shape[0] == 0 or free.shape[1] == 0:
        raise ValueError(f"free must have at least one cell, got shape {free.shape}")
    return free


def _check_connectivity(connectivity) -> int:
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be one of {CONNECTIVITIES}, got {connectivity!r}")
    return int(connectivity)


def _check_cell(cell, shape: tuple[int, int], name: str) -> tuple[int, int]:
    try:
        i, j = (int(c) for c in cell)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (i, j) pair of integers, got {cell!r}") from None
    if not (0 <= i < shape[0] and 0 <= j < shape[1]):
        raise ValueError(f"{name} {(i, j)} is outside the grid: i must be in [0, {shape[0]}), j in [0, {shape[1]})")
    return i, j


def _moves(connectivity: int) -> tuple[tuple[int, int], ...]:
    return _SIDE_MOVES + (_DIAGONAL_MOVES if connectivity == 8 else ())


def bfs_distances(free: np.ndarray, goal: tuple[int, int], connectivity: int = 4) -> np.ndarray:
    """Shortest-path cost from every cell to ``goal`` on the grid, from scratch.

    Breadth-first search for 4-connectivity (unit costs); Dijkstra for 8-connectivity (diagonal
    moves cost ``DIAGONAL_COST`` ~ sqrt(2), no corner cutting), so the costs are those
    :class:`DStarLite` uses.

    Args:
        free: boolean grid ``[nx, ny]``, ``True`` = free.
        goal: ``(i, j)`` goal cell.
        connectivity: 4 or 8.

    Returns:
        float64 array ``[nx, ny]``: the cost to the goal, ``inf`` where the goal cannot be reached,
        on blocked cells, and everywhere when the goal itself is blocked.

    Examples:
        >>> d = bfs_distances(np.ones((3, 4), bool), (0, 0))
        >>> float(d[2, 3])
        5.0
    """
    free = _check_grid(free)
    connectivity = _check_connectivity(connectivity)
    goal = _check_cell(goal, free.shape, "goal")
    nx, ny = free.shape
    dist = np.full(free.shape, INF)
    if not free[goal]:
        return dist
    dist[goal] = 0.0
    if connectivity == 4:
        queue = deque([goal])
        while queue:
            i, j = queue.popleft()
            d = dist[i, j] + 1.0
            for di, dj in _SIDE_MOVES:
                ni, nj = i + di, j + dj
                if 0 <= ni < nx and 0 <= nj < ny and free[ni, nj] and dist[ni, nj] == INF:
                    dist[ni, nj] = d
                    queue.append((ni, nj))
        return dist
    heap = [(0.0, goal)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue  # stale entry
        for di, dj in _SIDE_MOVES + _DIAGONAL_MOVES:
            ni, nj = i + di, j + dj
            if not (0 <= ni < nx and 0 <= nj < ny and free[ni, nj]):
                continue
            if di and dj and not (free[i + di, j] and free[i, j + dj]):
                continue  # no corner cutting
            nd = d + (DIAGONAL_COST if di and dj else 1.0)
            if nd < dist[ni, nj]:
                dist[ni, nj] = nd
                heapq.heappush(heap, (nd, (ni, nj)))
    return dist


class DStarLite:
    """Incremental D* Lite planner on a 2D occupancy grid (Koenig & Likhachev 2002, optimized version).

    The planner searches from the goal towards the agent (the start). Typical use: plan, take the
    second cell of :meth:`path`, :meth:`move_to` it, report the cells the sensors found changed with
    :meth:`update_cells`, ask for :meth:`path` again. :meth:`path` and :meth:`cost_to_goal` run
    :meth:`compute_shortest_path` themselves, so calling it explicitly is optional.

    Internally cells are flat indices ``i * ny + j`` and ``g``/``rhs`` Python lists (faster than
    NumPy scalar indexing in the inner loop). The priority queue is a ``heapq`` with lazy deletion:
    ``self._open`` maps each queued cell to its current key; heap entries whose key differs (or
    whose cell is no longer queued) are stale and skipped when they reach the top.

    Args:
        free: boolean grid ``[nx, ny]``, ``True`` = free (copied; change it via :meth:`update_cells`).
        start: ``(i, j)`` cell of the agent.
        goal: ``(i, j)`` goal cell.
        connectivity: 4 (default) or 8; see the module docstring for costs and corner cutting.

    Attributes:
        start: the agent's cell (set it with :meth:`move_to`).
        goal: the goal cell.
        expanded: vertex expansions, cumulative over the planner's life: every queue pop the
            search processes (including the pops that only re-queue a key made stale by the start
            moving); the measure of search work.
        queue_pushes: heap insertions, cumulative.
        km: the key modifier (sum of heuristic distances the start moved between replans).

    Examples:
        >>> free = np.ones((4, 5), bool)
        >>> free[1:3, 2] = False  # a wall in column 2
        >>> p = DStarLite(free, start=(1, 0), goal=(1, 4))
        >>> p.cost_to_goal((1, 0))
        6.0
        >>> p.move_to(p.path()[1])
        >>> p.update_cells([(0, 2)], False)  # the wall turns out longer
        1
        >>> p.path()[0], p.cost_to_goal(p.start)
        ((0, 0), 9.0)
    """

    def __init__(self, free: np.ndarray, start: tuple[int, int], goal: tuple[int, int], connectivity: int = 4):
        free = _check_grid(free)
        self.connectivity = _check_connectivity(connectivity)
        self.shape: tuple[int, int] = (int(free.shape[0]), int(free.shape[1]))
        self.start = _check_cell(start, self.shape, "start")
        self.goal = _check_cell(goal, self.shape, "goal")
        nx, ny = self.shape
        self._ny = ny
        self._free: list[bool] = free.ravel().tolist()
        self._moves = _moves(self.connectivity)
        n = nx * ny
        self._g = [INF] * n
        self._rhs = [INF] * n
        self._open: dict[int, tuple[float, float]] = {}
        self._heap: list[tuple[float, float, int]] = []
        self.km = 0.0
        self._last = self.start  # s_last of the paper: where the start was when km was last advanced
        self.expanded = 0
        self.queue_pushes = 0
        goal_v = self._index(self.goal)
        self._rhs[goal_v] = 0.0
        self._push(goal_v, (self._h(self.start, self.goal), 0.0))

    # ----------------------------------------------------------------- public API

    @property
    def free(self) -> np.ndarray:
        """The planner's current grid (a copy), ``True`` = free."""
        return np.array(self._free, dtype=bool).reshape(self.shape)

    def compute_shortest_path(self) -> None:
        """Repair the search until the cost from the start is known (``ComputeShortestPath``)."""
        self._compute(self._index(self.start))

    def path(self) -> list[tuple[int, int]]:
        """Cells from the start to the goal (both included) along a shortest path; ``[]`` if none.

        Follows, from the start, the successor ``s'`` minimising ``c(s, s') + g(s')`` (ties go to the
        first move in the order +i, -i, +j, -j, then the diagonals).
        """
        start_v = self._index(self.start)
        if self.cost_to_goal(self.start) == INF:
            return []
        goal_v = self._index(self.goal)
        cells, v = [self.start], start_v
        for _ in range(len(self._free)):
            if v == goal_v:
                return cells
            best, best_cost = -1, INF
            for w, c in self._succ(v):
                if c + self._g[w] < best_cost:
                    best, best_cost = w, c + self._g[w]
            if best < 0:
                break
            v = best
            cells.append(self._cell(v))
        raise RuntimeError("D* Lite path extraction did not reach the goal (inconsistent g values)")

    def cost_to_goal(self, cell: tuple[int, int]) -> float:
        """Shortest-path cost from ``cell`` to the goal; ``inf`` if it cannot reach the goal.

        Runs the search until ``cell``'s cost is settled (for the start this is exactly
        :meth:`compute_shortest_path`; other cells may need more expansions).
        """
        v = self._index(_check_cell(cell, self.shape, "cell"))
        goal_v = self._index(self.goal)
        if not (self._free[v] and self._free[goal_v]):
            return INF
        self._compute(v)
        # rhs, not g: the optimized termination test may stop with the queried cell
        # over-consistent (rhs < g), and then rhs holds the correct cost
        return 0.0 if v == goal_v else self._rhs[v]

    def move_to(self, cell: tuple[int, int]) -> None:
        """The agent advanced to ``cell``: it becomes the start.

        ``km`` is advanced by ``h(s_last, s_start)`` lazily, the next time keys are computed
        (:meth:`update_cells` or a search), as in the paper's main loop.
        """
        self.start = _check_cell(cell, self.shape, "cell")

    def update_cells(self, cells: Iterable[tuple[int, int]], free_values: bool | Sequence[bool]) -> int:
        """Set cells free or blocked and update the vertices whose edge costs changed.

        Only the changed cells and their neighbours (the 3x3 block for 8-connectivity, where a cell
        is also a corner of its neighbours' diagonals) are touched; the next search repairs the rest.

        Args:
            cells: ``(i, j)`` cells.
            free_values: one bool for all cells, or one per cell (``True`` = free).

        Returns:
            The number of cells whose state actually changed.
        """
        cells = [_check_cell(c, self.shape, "cell") for c in cells]
        if isinstance(free_values, (bool, np.bool_)):
            values = [bool(free_values)] * len(cells)
        else:
            values = [bool(x) for x in free_values]
            if len(values) != len(cells):
                raise ValueError(f"free_values must be one bool or one per cell: got {len(values)} for {len(cells)} cells")
        changed = {}
        for cell, value in zip(cells, values):
            v = self._index(cell)
            if self._free[v] != value:
                changed[v] = value  # the last value given for a cell wins
            else:
                changed.pop(v, None)
        if not changed:
            return 0
        self._advance_km()
        # every vertex with an edge whose cost can change: the changed cells and their neighbours
        affected = set(changed)
        for v in changed:
            affected.update(w for w, _ in self._neighbours(v))
        old = {v: list(self._edges(v)) for v in affected}
        for v, value in changed.items():
            self._free[v] = value
        goal_v = self._index(self.goal)
        for u in affected:
            for (w, c_old), (_, c_new) in zip(old[u], self._edges(u)):
                if c_old == c_new:
                    continue
                if u != goal_v:
                    if c_old > c_new:
                        self._rhs[u] = min(self._rhs[u], c_new + self._g[w])
                    elif self._rhs[u] == c_old + self._g[w]:
                        self._rhs[u] = self._min_succ(u)
                self._update_vertex(u)
        return len(changed)

    # ----------------------------------------------------------------- grid helpers

    def _index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self._ny + cell[1]

    def _cell(self, v: int) -> tuple[int, int]:
        return divmod(v, self._ny)

    def _h(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Manhattan (4) or octile (8) distance: consistent with the move costs."""
        di, dj = abs(a[0] - b[0]), abs(a[1] - b[1])
        if self.connectivity == 4:
            return float(di + dj)
        lo = min(di, dj)
        return float(max(di, dj) - lo) + DIAGONAL_COST * lo

    def _neighbours(self, v: int):
        """(w, (di, dj)) for every in-grid neighbour cell, whatever its state."""
        i, j = divmod(v, self._ny)
        nx, ny = self.shape
        for di, dj in self._moves:
            ni, nj = i + di, j + dj
            if 0 <= ni < nx and 0 <= nj < ny:
                yield ni * ny + nj, (di, dj)

    def _edges(self, v: int):
        """(w, cost) for every in-grid neighbour, cost ``inf`` where the move is blocked."""
        free, ny = self._free, self._ny
        for w, (di, dj) in self._neighbours(v):
            if not (free[v] and free[w]):
                yield w, INF
            elif di and dj:
                # the two cells beside the diagonal: (i + di, j) and (i, j + dj)
                yield w, (DIAGONAL_COST if free[v + di * ny] and free[v + dj] else INF)
            else:
                yield w, 1.0

    def _succ(self, v: int):
        """(w, cost) for the moves out of ``v`` with finite cost (the graph is undirected: Pred = Succ)."""
        return ((w, c) for w, c in self._edges(v) if c != INF)

    def _min_succ(self, v: int) -> float:
        g = self._g
        return min((c + g[w] for w, c in self._succ(v)), default=INF)

    # ----------------------------------------------------------------- D* Lite core

    def _key(self, v: int) -> tuple[float, float]:
        m = min(self._g[v], self._rhs[v])
        return m + self._h(self.start, self._cell(v)) + self.km, m

    def _push(self, v: int, key: tuple[float, float]) -> None:
        self._open[v] = key
        heapq.heappush(self._heap, (key[0], key[1], v))
        self.queue_pushes += 1

    def _top(self) -> tuple[tuple[float, float], int]:
        """Smallest current key and its cell, ``((inf, inf), -1)`` if the queue is empty."""
        heap, open_ = self._heap, self._open
        while heap:
            k1, k2, v = heap[0]
            if open_.get(v) == (k1, k2):
                return (k1, k2), v
            heapq.heappop(heap)  # stale: removed, or re-keyed since
        return (INF, INF), -1

    def _update_vertex(self, v: int) -> None:
        """``UpdateVertex``: queued exactly when locally inconsistent (g != rhs), with a fresh key."""
        if self._g[v] != self._rhs[v]:
            key = self._key(v)
            if self._open.get(v) != key:
                self._push(v, key)
        else:
            self._open.pop(v, None)

    def _advance_km(self) -> None:
        if self.start != self._last:
            self.km += self._h(self._last, self.start)
            self._last = self.start

    def _compute(self, target: int) -> None:
        """``ComputeShortestPath`` until ``target`` (normally the start) is settled.

        Stops at once when the target or the goal is blocked (no path; the queue keeps the pending
        work for later).
        """
        if not (self._free[target] and self._free[self._index(self.goal)]):
            return
        self._advance_km()
        g, rhs, open_ = self._g, self._rhs, self._open
        goal_v = self._index(self.goal)
        while True:
            k_old, u = self._top()
            if u < 0 or not (k_old < self._key(target) or rhs[target] > g[target]):
                return
            self.expanded += 1
            k_new = self._key(u)
            if k_old < k_new:  # the key was computed for an older start: re-queue it
                self._push(u, k_new)
            elif g[u] > rhs[u]:  # over-consistent: settle g, relax the predecessors
                g[u] = rhs[u]
                del open_[u]
                for s, c in self._succ(u):
                    if s != goal_v:
                        rhs[s] = min(rhs[s], c + g[u])
                    self._update_vertex(s)
            else:  # under-consistent: g was too low, raise it and repair whoever relied on it
                g_old, g[u] = g[u], INF
                for s, c in self._succ(u):
                    if s != goal_v and rhs[s] == c + g_old:
                        rhs[s] = self._min_succ(s)
                    self._update_vertex(s)
                self._update_vertex(u)  # rhs(u) does not depend on g(u): no self-edges
