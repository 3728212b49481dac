"""D* Lite incremental replanning vs. planning from scratch, as an agent discovers obstacles.

``python -m imap.bench.planning [--size N] [--density P] [--grids G] [--connectivity 4|8]`` builds
``G`` seeded random ``N x N`` grids (obstacle probability ``P``; start and goal in opposite corners,
connected). The agent starts from an all-free map, senses the true grid within ``--radius`` cells
(a square window) and moves one cell along its path per step. On every step that discovers
obstacles (a *replan*), in one process and interleaved so that machine noise hits all alike:

* ``replan_ms``: the agent's own planner, ``update_cells`` + ``compute_shortest_path`` + ``path``;
* ``scratch_ms``: a fresh ``DStarLite`` on the same known grid and start, built + searched + ``path``;
* ``bfs_ms``: ``bfs_distances`` from the goal on the same grid (the distance field only).

All three must agree on the cost to the goal (checked). Times and ``expanded_*`` (vertex
expansions) are means per replan. A 20x20 grid is run first as warm-up.

Last line: ``{"bench": "planning", "replan_ms": ..., "scratch_ms": ..., "ratio": ..., ...}``
(``ratio`` = scratch_ms / replan_ms).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from imap.planning import DStarLite, bfs_distances


def make_grid(rng: np.random.Generator, size: int, density: float, connectivity: int) -> np.ndarray:
    """A random grid whose corners (0, 0) and (size-1, size-1) are free and connected."""
    for _ in range(1000):
        truth = rng.random((size, size)) >= density
        truth[0, 0] = truth[-1, -1] = True
        if bfs_distances(truth, (size - 1, size - 1), connectivity)[0, 0] < np.inf:
            return truth
    raise RuntimeError(f"no connected {size}x{size} grid at density {density} in 1000 draws")


def run_episode(truth: np.ndarray, radius: int, connectivity: int) -> dict[str, list[float]]:
    """Drive the agent from (0, 0) to the far corner; per-replan timings and expansion counts."""
    n = truth.shape[0]
    start, goal = (0, 0), (n - 1, n - 1)
    known = np.ones_like(truth)
    planner = DStarLite(known, start, goal, connectivity)
    path = planner.path()
    rec: dict[str, list[float]] = {k: [] for k in ("replan", "scratch", "bfs", "exp_inc", "exp_scratch")}
    for _ in range(4 * truth.size):
        if planner.start == goal:
            return rec
        i, j = planner.start
        i0, j0 = max(i - radius, 0), max(j - radius, 0)
        window = (slice(i0, i + radius + 1), slice(j0, j + radius + 1))
        seen = [(int(a) + i0, int(b) + j0) for a, b in np.argwhere(known[window] & ~truth[window])]
        if seen:
            known[tuple(np.array(seen).T)] = False
            before = planner.expanded
            t0 = time.perf_counter()
            planner.update_cells(seen, False)
            planner.compute_shortest_path()
            path = planner.path()
            t1 = time.perf_counter()
            fresh = DStarLite(known, planner.start, goal, connectivity)
            fresh.compute_shortest_path()
            fresh_path = fresh.path()
            t2 = time.perf_counter()
            dist = bfs_distances(known, goal, connectivity)
            t3 = time.perf_counter()
            cost = planner.cost_to_goal(planner.start)
            if not (cost == fresh.cost_to_goal(planner.start) == dist[planner.start]) or not fresh_path:
                raise AssertionError(f"planners disagree at {planner.start}: {cost}, {dist[planner.start]}")
            rec["replan"].append(t1 - t0)
            rec["scratch"].append(t2 - t1)
            rec["bfs"].append(t3 - t2)
            rec["exp_inc"].append(planner.expanded - before)
            rec["exp_scratch"].append(fresh.expanded)
        planner.move_to(path[1])
        path = path[1:]  # still a shortest path while nothing changes
    raise RuntimeError("the agent did not reach the goal")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=100, help="grid side (cells)")
    p.add_argument("--density", type=float, default=0.25, help="obstacle probability per cell")
    p.add_argument("--grids", type=int, default=3, help="random grids (episodes)")
    p.add_argument("--radius", type=int, default=2, help="sensing radius (cells, square window)")
    p.add_argument("--connectivity", type=int, default=4, choices=(4, 8))
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    run_episode(make_grid(rng, 20, args.density, args.connectivity), args.radius, args.connectivity)  # warm-up
    rec: dict[str, list[float]] = {}
    for _ in range(args.grids):
        for k, v in run_episode(make_grid(rng, args.size, args.density, args.connectivity), args.radius,
                                args.connectivity).items():
            rec.setdefault(k, []).extend(v)
    ms = {k: 1e3 * float(np.mean(rec[k])) for k in ("replan", "scratch", "bfs")}
    exp_inc, exp_scratch = float(np.mean(rec["exp_inc"])), float(np.mean(rec["exp_scratch"]))
    replans = len(rec["replan"])
    print(f"{args.grids} grids {args.size}x{args.size}, density {args.density}, {args.connectivity}-connected, "
          f"sensing radius {args.radius}: {replans} replans (means per replan)")
    print(f"  D* Lite incremental   {ms['replan']:8.3f} ms   {exp_inc:8.1f} expansions")
    print(f"  D* Lite from scratch  {ms['scratch']:8.3f} ms   {exp_scratch:8.1f} expansions")
    print(f"  BFS distance field    {ms['bfs']:8.3f} ms")
    print(f"  ratio scratch/incr.   {ms['scratch'] / ms['replan']:8.2f}")
    out = {"bench": "planning", "size": args.size, "connectivity": args.connectivity, "replans": replans,
           "replan_ms": round(ms["replan"], 3), "scratch_ms": round(ms["scratch"], 3), "bfs_ms": round(ms["bfs"], 3),
           "ratio": round(ms["scratch"] / ms["replan"], 2), "bfs_ratio": round(ms["bfs"] / ms["replan"], 2),
           "expanded_incremental": round(exp_inc, 1), "expanded_scratch": round(exp_scratch, 1)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
