"""Path planning on the navigation grid.

:class:`DStarLite` replans incrementally as the agent moves and discovers obstacles;
:func:`bfs_distances` is the from-scratch reference (BFS for 4-connectivity, Dijkstra for 8).
Cells are ``(i, j)`` indices into a boolean ``free[i, j]`` grid, as in :class:`imap.sim.grid.NavGrid`.

Examples:
    >>> import numpy as np
    >>> from imap.planning import DStarLite
    >>> DStarLite(np.ones((3, 3), bool), start=(0, 0), goal=(2, 2)).cost_to_goal((0, 0))
    4.0
"""

from imap.planning.dstar_lite import CONNECTIVITIES, DIAGONAL_COST, DStarLite, bfs_distances

__all__ = ["CONNECTIVITIES", "DIAGONAL_COST", "DStarLite", "bfs_distances"]
