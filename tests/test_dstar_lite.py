"""D* Lite against a from-scratch BFS / Dijkstra on seeded random grids, static and changing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imap.planning import DIAGONAL_COST, DStarLite, bfs_distances

SQRT2 = math.sqrt(2.0)


def random_grid(rng: np.random.Generator, shape, density: float) -> np.ndarray:
    return rng.random(shape) >= density


def random_free_cell(rng: np.random.Generator, free: np.ndarray) -> tuple[int, int]:
    cells = np.argwhere(free)
    return tuple(int(x) for x in cells[rng.integers(len(cells))])


def step_cost(a, b) -> float:
    return DIAGONAL_COST if a[0] != b[0] and a[1] != b[1] else 1.0


def check_path(planner: DStarLite, free: np.ndarray, connectivity: int) -> None:
    """The planner's path and cost are optimal for ``free`` (checked against a fresh BFS/Dijkstra).

    Costs are compared exactly: with ``DIAGONAL_COST`` every sum is exact in float64.
    """
    start, goal = planner.start, planner.goal
    dist = bfs_distances(free, goal, connectivity)
    expected = dist[start]
    cost = planner.cost_to_goal(start)
    path = planner.path()
    if expected == math.inf:
        assert cost == math.inf
        assert path == []
        return
    assert cost == expected
    assert path[0] == start and path[-1] == goal
    for a, b in zip(path, path[1:]):
        di, dj = abs(a[0] - b[0]), abs(a[1] - b[1])
        assert (di, dj) in ((1, 0), (0, 1)) or (connectivity == 8 and (di, dj) == (1, 1)), (a, b)
        assert free[a] and free[b]
        if di and dj:  # no corner cutting
            assert free[a[0], b[1]] and free[b[0], a[1]], (a, b)
    assert sum(step_cost(a, b) for a, b in zip(path, path[1:])) == expected


def fresh_cost(free: np.ndarray, start, goal, connectivity: int) -> float:
    return DStarLite(free, start, goal, connectivity).cost_to_goal(start)


# ---------------------------------------------------------------- reference


def test_bfs_distances_open_grid_is_manhattan_or_octile():
    free = np.ones((7, 5), bool)
    i, j = np.meshgrid(np.arange(7), np.arange(5), indexing="ij")
    di, dj = np.abs(i - 2), np.abs(j - 1)
    np.testing.assert_array_equal(bfs_distances(free, (2, 1), 4), di + dj)
    octile = np.maximum(di, dj) + (SQRT2 - 1) * np.minimum(di, dj)
    np.testing.assert_allclose(bfs_distances(free, (2, 1), 8), octile)


def test_bfs_distances_blocked_and_unreachable():
    free = np.ones((3, 3), bool)
    free[1, :] = False
    d = bfs_distances(free, (0, 0), 4)
    assert d.dtype == np.float64
    assert d[0, 2] == 2.0 and np.isinf(d[1:]).all()
    free[0, 0] = False
    assert np.isinf(bfs_distances(free, (0, 0), 8)).all()


def test_no_corner_cutting_8_connected():
    free = np.ones((2, 2), bool)
    free[0, 1] = False
    p = DStarLite(free, (0, 0), (1, 1), connectivity=8)
    assert p.cost_to_goal((0, 0)) == 2.0  # around the corner, not sqrt(2) through it
    assert p.path() == [(0, 0), (1, 0), (1, 1)]
    free[1, 0] = False
    assert DStarLite(free, (0, 0), (1, 1), connectivity=8).path() == []
    free = np.ones((2, 2), bool)
    assert DStarLite(free, (0, 0), (1, 1), connectivity=8).cost_to_goal((0, 0)) == DIAGONAL_COST
    assert DIAGONAL_COST == pytest.approx(SQRT2, abs=1e-9)


# ---------------------------------------------------------------- static grids


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("shape", [(8, 8), (23, 17), (40, 40)])
@pytest.mark.parametrize("density", [0.0, 0.2, 0.35])
def test_static_paths_are_optimal(connectivity, shape, density):
    rng = np.random.default_rng([connectivity, *shape, int(density * 100)])
    for _ in range(4):
        free = random_grid(rng, shape, density)
        start, goal = random_free_cell(rng, free), random_free_cell(rng, free)
        planner = DStarLite(free, start, goal, connectivity)
        planner.compute_shortest_path()
        check_path(planner, free, connectivity)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_cost_to_goal_of_any_cell_matches_bfs(connectivity):
    rng = np.random.default_rng(7 + connectivity)
    free = random_grid(rng, (30, 25), 0.25)
    start, goal = random_free_cell(rng, free), random_free_cell(rng, free)
    planner = DStarLite(free, start, goal, connectivity)
    dist = bfs_distances(free, goal, connectivity)
    for _ in range(60):
        cell = tuple(int(x) for x in rng.integers(0, free.shape))
        assert planner.cost_to_goal(cell) == dist[cell]


def test_start_equals_goal():
    p = DStarLite(np.ones((3, 3), bool), (1, 1), (1, 1))
    assert p.path() == [(1, 1)] and p.cost_to_goal((1, 1)) == 0.0


def test_hand_made_corridor():
    free = np.zeros((3, 6), bool)
    free[0, :] = True
    free[:, 5] = True
    free[2, :] = True
    p = DStarLite(free, (2, 0), (0, 0))
    assert p.path() == [(2, c) for c in range(6)] + [(1, 5)] + [(0, c) for c in range(5, -1, -1)]
    assert p.cost_to_goal((2, 0)) == 12.0


# ---------------------------------------------------------------- unreachable, blocked start / goal


@pytest.mark.parametrize("connectivity", [4, 8])
def test_enclosed_goal_is_unreachable_until_a_wall_opens(connectivity):
    free = np.ones((9, 9), bool)
    free[3:6, 3:6] = False
    free[4, 4] = True  # goal inside a closed box
    p = DStarLite(free, (0, 0), (4, 4), connectivity)
    assert p.path() == [] and p.cost_to_goal((0, 0)) == math.inf
    assert p.update_cells([(3, 4)], True) == 1
    free[3, 4] = True
    check_path(p, free, connectivity)
    p.update_cells([(3, 4)], [False])
    free[3, 4] = False
    assert p.path() == []


def test_blocked_goal_or_start_gives_no_path():
    free = np.ones((6, 6), bool)
    free[5, 5] = False
    assert DStarLite(free, (0, 0), (5, 5)).path() == []
    assert DStarLite(free, (0, 0), (5, 5)).cost_to_goal((0, 0)) == math.inf
    p = DStarLite(free, (5, 5), (0, 0))
    assert p.path() == [] and p.cost_to_goal((5, 5)) == math.inf
    p.update_cells([(5, 5)], True)
    assert p.cost_to_goal((5, 5)) == 10.0
    # the goal becoming blocked while planning, then free again
    p = DStarLite(np.ones((6, 6), bool), (0, 0), (3, 3))
    assert p.cost_to_goal((0, 0)) == 6.0
    p.update_cells([(3, 3)], False)
    assert p.path() == [] and p.cost_to_goal((0, 0)) == math.inf
    p.update_cells([(3, 3)], True)
    assert p.cost_to_goal((0, 0)) == 6.0 and p.path()[-1] == (3, 3)


# ---------------------------------------------------------------- replanning


def _change(rng: np.random.Generator, planner: DStarLite, free: np.ndarray) -> None:
    """One random event: block cells on or next to the path, free some blocked cells, or move."""
    path = planner.path()
    kind = rng.choice(["block_path", "block_near", "free", "move"], p=[0.35, 0.2, 0.2, 0.25])
    protected = {planner.start, planner.goal}
    cells: list[tuple[int, int]] = []
    value = False
    if kind == "move" and len(path) > 1:
        planner.move_to(path[min(len(path) - 1, int(rng.integers(1, 4)))])
        return
    if kind == "block_path" and len(path) > 2:
        k = int(rng.integers(1, 3))
        cells = [path[int(x)] for x in rng.integers(1, len(path) - 1, size=k)]
    elif kind == "block_near" and path:
        c = path[int(rng.integers(len(path)))]
        for _ in range(3):
            cell = (c[0] + int(rng.integers(-2, 3)), c[1] + int(rng.integers(-2, 3)))
            if 0 <= cell[0] < free.shape[0] and 0 <= cell[1] < free.shape[1]:
                cells.append(cell)
    else:
        blocked = np.argwhere(~free)
        if len(blocked):
            cells = [tuple(int(x) for x in blocked[i]) for i in rng.integers(len(blocked), size=3)]
        value = True
    cells = [c for c in cells if c not in protected]
    planner.update_cells(cells, value)
    for c in cells:
        free[c] = value


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("shape, density", [((15, 15), 0.1), ((30, 20), 0.25), ((40, 40), 0.3)])
def test_replanning_stays_optimal(connectivity, shape, density):
    """Also the regression test for exact ties: with a plain float sqrt(2) diagonal, the 8-connected
    cases stopped the search with a wrong cost (rounding noise in the keys' first component)."""
    rng = np.random.default_rng([connectivity, *shape, 11])
    for _ in range(2):
        free = random_grid(rng, shape, density)
        start, goal = random_free_cell(rng, free), random_free_cell(rng, free)
        planner = DStarLite(free, start, goal, connectivity)
        check_path(planner, free, connectivity)
        for _ in range(30):
            _change(rng, planner, free)
            np.testing.assert_array_equal(planner.free, free)
            check_path(planner, free, connectivity)
            assert planner.cost_to_goal(planner.start) == fresh_cost(free, planner.start, goal, connectivity)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_agent_reaches_goal_discovering_obstacles(connectivity):
    """The navigation loop: start from an all-free map, sense a 2-cell radius, move one cell."""
    rng = np.random.default_rng(3 + connectivity)
    truth = random_grid(rng, (25, 25), 0.25)
    start, goal = (0, 0), (24, 24)
    truth[start] = truth[goal] = True
    known = np.ones_like(truth)
    planner = DStarLite(known, start, goal, connectivity)
    reachable = bfs_distances(truth, goal, connectivity)[start] < math.inf
    for _ in range(2000):
        i, j = planner.start
        window = (slice(max(i - 2, 0), i + 3), slice(max(j - 2, 0), j + 3))
        seen = np.argwhere(known[window] & ~truth[window]) + [window[0].start, window[1].start]
        planner.update_cells([tuple(c) for c in seen], False)
        known[tuple(seen.T)] = False
        check_path(planner, known, connectivity)
        path = planner.path()
        if len(path) <= 1:
            break
        planner.move_to(path[1])
    assert (planner.start == goal) == reachable
    if not reachable:
        assert planner.path() == []


def test_incremental_replanning_expands_fewer_vertices_than_from_scratch():
    rng = np.random.default_rng(60)
    free = random_grid(rng, (60, 60), 0.2)
    start, goal = (2, 2), (57, 57)
    free[start] = free[goal] = True
    planner = DStarLite(free, start, goal)
    path = planner.path()
    assert path, "seeded grid should connect start and goal"
    for cell in path[1:6]:  # the agent advances five cells
        planner.move_to(cell)
    blocked = path[8]  # an obstacle appears a few cells ahead, on the path
    before = planner.expanded
    planner.update_cells([blocked], False)
    free[blocked] = False
    check_path(planner, free, 4)
    incremental = planner.expanded - before
    scratch = DStarLite(free, planner.start, goal)
    scratch.compute_shortest_path()
    assert scratch.cost_to_goal(planner.start) == planner.cost_to_goal(planner.start)
    assert 0 < incremental < scratch.expanded / 5, (incremental, scratch.expanded)


def test_update_cells_counts_real_changes_and_last_value_wins():
    p = DStarLite(np.ones((5, 5), bool), (0, 0), (4, 4))
    p.compute_shortest_path()
    assert p.update_cells([(2, 2)], True) == 0  # already free
    before = p.expanded
    p.compute_shortest_path()
    assert p.expanded == before  # nothing changed, nothing to repair
    assert p.update_cells([(2, 2), (2, 2)], [False, True]) == 0
    assert p.update_cells(np.array([[1, 1], [3, 3]]), np.array([False, False])) == 2
    assert not p.free[1, 1] and not p.free[3, 3]


# ---------------------------------------------------------------- errors


def test_errors():
    free = np.ones((4, 5), bool)
    with pytest.raises(ValueError, match="2D boolean array"):
        DStarLite(np.ones((4, 5, 1), bool), (0, 0), (1, 1))
    with pytest.raises(ValueError, match="dtype bool.*int64"):
        DStarLite(np.ones((4, 5), np.int64), (0, 0), (1, 1))
    with pytest.raises(ValueError, match=r"at least one cell"):
        DStarLite(np.ones((0, 5), bool), (0, 0), (1, 1))
    with pytest.raises(ValueError, match=r"start \(4, 0\) is outside the grid: i must be in \[0, 4\)"):
        DStarLite(free, (4, 0), (1, 1))
    with pytest.raises(ValueError, match=r"goal \(0, -1\) is outside the grid.*j in \[0, 5\)"):
        DStarLite(free, (0, 0), (0, -1))
    with pytest.raises(ValueError, match=r"start must be an \(i, j\) pair"):
        DStarLite(free, 3, (0, 0))
    with pytest.raises(ValueError, match=r"connectivity must be one of \(4, 8\), got 6"):
        DStarLite(free, (0, 0), (1, 1), connectivity=6)
    p = DStarLite(free, (0, 0), (1, 1))
    with pytest.raises(ValueError, match="cell .* outside the grid"):
        p.update_cells([(9, 9)], False)
    with pytest.raises(ValueError, match="one bool or one per cell: got 1 for 2 cells"):
        p.update_cells([(1, 2), (2, 2)], [False])
    with pytest.raises(ValueError, match="outside the grid"):
        p.move_to((-1, 0))
    with pytest.raises(ValueError, match="outside the grid"):
        p.cost_to_goal((0, 5))
    with pytest.raises(ValueError, match=r"connectivity must be one of \(4, 8\)"):
        bfs_distances(free, (0, 0), connectivity=9)
    with pytest.raises(ValueError, match="dtype bool"):
        bfs_distances(free.astype(float), (0, 0))
