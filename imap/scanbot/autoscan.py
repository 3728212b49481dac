"""``AutoscanPolicy``: ScanBot's hierarchical autoscanning loop (Algorithm 1) as an ``imap-eval`` policy.

Each env runs a small state machine, one low-level action per :meth:`AutoscanPolicy.act` call:

* ``GLOBAL`` — pick a region-of-interest (ROI) goal cell on the env's 2-D quality map
  (:class:`~imap.mapping.quality_grid.QualityGrid`, filled from every observation's depth, ``K``,
  ``T_world_cam`` and instance image). By default a frontier heuristic (:func:`roi_utility`,
  :meth:`AutoscanPolicy._choose_roi`); with ``global_checkpoint`` the global policy trained with PPO
  on the macro env :mod:`imap.scanbot.global_env` picks one of 8 x 8 ROI blocks of the egocentric
  crop (:mod:`imap.scanbot.learned_roi`).
* ``NAVIGATE`` — D* Lite (:class:`~imap.planning.dstar_lite.DStarLite`, 4-connected) from the agent's
  nav-grid cell to the goal on the known floor plan (``grid.reachable``), replanned with
  ``update_cells`` when a move fails; the camera is pitched 30 degrees down so it scans the counters
  while walking. On arrival it turns to the heading whose 90-degree cone holds the most unexplored
  map cells.
* ``LOCAL`` — next-best views over the unscanned objects of the object bank near the ROI, ``k`` at a
  time (:func:`candidate_viewpoints`, :func:`select_viewpoint`: ScanBot's heuristic of the five
  nearest views), each view reached with D* Lite and then faced (yaw towards the object, pitch towards
  its height), until the batch is scanned or no feasible viewpoint is left (STOP); then the next
  batch, and back to ``GLOBAL`` when none is left.

The object bank is built from the observations only: every movable object (``kind == "object"`` of the
kitchen's id table, as the quality map's semantic channels use it) that appeared in the instance images,
with its observed pixels' centroid and, per viewing-direction bin (the 8 bins of the quality map), the
best view quality ``q(d)`` of its pixels. An object is *scanned* when ``scanned_bins`` bins reach
``bin_quality``. Ground-truth completeness is never read. Like the ``frontier`` baseline it uses the
floor plan and its exact grid pose (``world.agent``); unlike it, it does not interact unless
``interact=True`` (greedy take/put as ``frontier``; ScanBot only scans).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import torch

from imap import keys
from imap.mapping.quality_grid import QualityGrid, QualityMapConfig, quality_score, semantic_lut, view_bin
from imap.planning.dstar_lite import DStarLite, bfs_distances
from imap.policy_base import HEADINGS, NAV_CELL, GridWalkingPolicy
from imap.scanbot.learned_roi import choose_roi_learned, load_global_policy

GLOBAL, NAVIGATE, LOCAL = "global", "navigate", "local"


@dataclass
class AutoscanConfig:
    """Settings of :class:`AutoscanPolicy` (distances in metres, budgets in low-level steps)."""

    k: int = 3
    """Objects per local batch (taken from the object bank, nearest to the ROI first)."""
    roi_radius: float = 1.5
    """Objects whose centroid lies within this of the ROI goal belong to the ROI."""
    window: float = 1.0
    """Half side of the square window around a cell that :func:`roi_utility` sums over."""
    w_unexplored: float = 1.0
    """ROI utility per unexplored map cell (inside the room) in the window."""
    w_quality: float = 0.25
    """ROI utility per obstacle map cell in the window whose best view quality is below ``bin_quality``."""
    w_object: float = 20.0
    """ROI utility per unscanned bank object within ``roi_radius``."""
    min_utility: float = 6.0
    """Cells with a lower utility are not ROI candidates (the region is done)."""
    dist_offset: float = 3.0
    """ROI score = utility / (path length in nav cells + dist_offset): nearby regions first."""
    roi_exclusion: float = 0.6
    """New ROI goals keep this distance from the previous goals."""
    view_min: float = 0.4
    """Nearest horizontal distance of a viewpoint to its object."""
    view_max: float = 1.5
    """Farthest horizontal distance of a viewpoint to its object (the quality map's ``d_best``)."""
    nearest: int = 5
    """ScanBot's heuristic: choose among the ``nearest`` closest feasible viewpoints."""
    min_view_gain: float = 0.25
    """A viewpoint is feasible only if its expected quality gain (sum over the batch) reaches this."""
    fov_margin_deg: float = 10.0
    """An object counts as in view within ``fovx / 2 - fov_margin_deg`` of the heading."""
    scanned_bins: int = 3
    """An object is scanned when this many of its view bins have quality >= ``bin_quality``."""
    bin_quality: float = 0.5
    """Quality that fills a view bin."""
    min_pixels: int = 6
    """Sampled pixels (stride 2) of an object before it enters the bank."""
    max_misses: int = 2
    """Views aimed at an object that add no quality to it before it is given up (occluded)."""
    local_steps: int = 150
    """Low-level steps the local loop may spend per ROI."""
    nav_slack: int = 16
    """Navigation budget to a goal: 2 x path length + 12 + nav_slack steps, then it is abandoned."""
    scan_pitch_deg: float = 30.0
    """Camera pitch (down) while navigating."""
    look_range: float = 3.0
    """On arriving at an ROI: count unexplored cells up to this distance per heading."""
    map_cell: float = 0.125
    """Quality map cell (m); must divide the nav grid's 0.25 m."""
    map_extent: float = 12.0
    """Side of the quality map (m), centred on the room."""

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any] | None) -> "AutoscanConfig":
        from imap.config import dataclass_options

        return cls(**dataclass_options(cls, m, "autoscan"))

    def map_config(self) -> QualityMapConfig:
        cfg = QualityMapConfig(cell=self.map_cell, extent=self.map_extent)
        cfg.validate()
        if abs(NAV_CELL / self.map_cell - round(NAV_CELL / self.map_cell)) > 1e-9:
            raise ValueError(f"autoscan map_cell must divide the nav cell {NAV_CELL} m, got {self.map_cell}")
        return cfg


# --------------------------------------------------------------------------- pure helpers (unit-tested)
def box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """Sum of ``a`` over the ``(2r+1) x (2r+1)`` window around every cell (zero outside)."""
    p = np.pad(a.astype(np.float64), ((r + 1, r), (r + 1, r)))
    s = p.cumsum(0).cumsum(1)
    k = 2 * r + 1
    return s[k:, k:] - s[:-k, k:] - s[k:, :-k] + s[:-k, :-k]


@dataclass
class Viewpoint:
    """A candidate view: stand in nav ``cell``, face ``yaw_steps``, pitch ``pitch_steps``; aimed at ``target``."""

    cell: tuple[int, int]
    yaw_steps: int
    pitch_steps: int
    target: int
    gain: float
    cost: float = 0.0
    before: int = 0  # the target's filled view bins when the view was chosen


def candidate_viewpoints(free: np.ndarray, objects: Mapping[int, np.ndarray], bins: Mapping[int, np.ndarray],
                         cfg: AutoscanConfig, n_yaw: int, look_deg: float, pitch_range: tuple[int, int],
                         eye_height: float, fovx_deg: float, d_best: float, d_max: float,
                         used: set = frozenset()) -> list[Viewpoint]:
    """Feasible viewpoints around the batch ``objects`` (``{id: centroid (3,)}``).

    For every object and every free nav cell whose centre lies ``view_min .. view_max`` (horizontal)
    from the object's centroid: the heading of the ``n_yaw`` headings nearest to the object's direction,
    the pitch (multiple of ``look_deg`` in ``pitch_range``) nearest to its height. Its gain is the sum
    over the batch objects in view (within ``fovx / 2 - fov_margin``, 3-D distance < ``d_max``) of
    ``max(0, q(d) - bins[id][b])``, ``b`` the view-direction bin (point -> camera) of the quality map.
    Feasibility mask: a free cell, ``(cell, yaw)`` not in ``used``, gain >= ``min_view_gain``.
    Duplicates ``(cell, yaw)`` keep the larger gain.
    """
    out: dict[tuple, Viewpoint] = {}
    cells = np.argwhere(free)
    if not len(cells) or not objects:
        return []
    cx, cy = (cells[:, 0] + 0.5) * NAV_CELL, (cells[:, 1] + 0.5) * NAV_CELL
    yaw_step = 2 * math.pi / n_yaw
    half_fov = math.radians(fovx_deg / 2 - cfg.fov_margin_deg)
    n_bins = len(next(iter(bins.values())))
    ids = list(objects)
    P = np.stack([objects[o] for o in ids])  # (M, 3)
    for o in ids:
        c = objects[o]
        d = np.hypot(c[0] - cx, c[1] - cy)
        for idx in np.flatnonzero((d >= cfg.view_min) & (d <= cfg.view_max)):
            cell = (int(cells[idx, 0]), int(cells[idx, 1]))
            ang = math.atan2(c[1] - cy[idx], c[0] - cx[idx])
            yaw = int(round(ang / yaw_step)) % n_yaw
            if (cell, yaw) in used:
                continue
            pitch = int(round(math.degrees(math.atan2(eye_height - c[2], d[idx])) / look_deg))
            pitch = min(max(pitch, pitch_range[0]), pitch_range[1])
            # gain over every batch object in view
            dx, dy = cx[idx] - P[:, 0], cy[idx] - P[:, 1]  # point -> camera
            d3 = np.sqrt(dx ** 2 + dy ** 2 + (eye_height - P[:, 2]) ** 2)
            off = np.abs((np.arctan2(-dy, -dx) - yaw * yaw_step + math.pi) % (2 * math.pi) - math.pi)
            b = view_bin(dx, dy, n_bins)
            q = quality_score(d3, d_best, d_max)
            have = np.array([bins[m][bb] for m, bb in zip(ids, b)])
            inview = (off <= half_fov) & (d3 < d_max)
            gain = float(np.sum(np.where(inview, np.maximum(q - have, 0.0), 0.0)))
            if gain < cfg.min_view_gain:
                continue
            key = (cell, yaw)
            if key not in out or out[key].gain < gain:
                out[key] = Viewpoint(cell, yaw, pitch, o, gain)
    return list(out.values())


def select_viewpoint(cands: list[Viewpoint], dist: np.ndarray, heading: int, n_yaw: int,
                     nearest: int = 5) -> Viewpoint | None:
    """ScanBot's "five nearest views" heuristic: of the feasible candidates, take the ``nearest`` with the
    smallest travel cost (path length in nav cells on the planner's grid from the agent, ``dist``, plus
    the rotations needed, a third of a cell each when already at the cell — a tie-break), and choose the
    one with the largest gain among them (ties: the nearer). ``None`` when no candidate is reachable.
    """
    scored = []
    for v in cands:
        d = float(dist[v.cell])
        if not math.isfinite(d):
            continue
        turn = min((v.yaw_steps - heading) % n_yaw, (heading - v.yaw_steps) % n_yaw)
        v.cost = d + (turn / 3.0 if d == 0 else 0.0)
        scored.append(v)
    if not scored:
        return None
    scored.sort(key=lambda v: (v.cost, -v.gain, v.cell, v.yaw_steps))
    return max(scored[:nearest], key=lambda v: (v.gain, -v.cost))


# --------------------------------------------------------------------------- per-env state
@dataclass
class _Bank:
    """Per-id observation statistics (the object bank)."""

    counts: np.ndarray
    sums: np.ndarray
    bins: np.ndarray
    done: set = field(default_factory=set)  # objects whose local loop has stopped

    def centroid(self, o: int) -> np.ndarray:
        return self.sums[o] / max(self.counts[o], 1)


class _EnvState:
    """Per-env memory of :class:`AutoscanPolicy`."""

    def __init__(self, world, cfg: AutoscanConfig, qcfg: QualityMapConfig, max_ids: int):
        k = world.kitchen
        self.grid = k.grid
        self.free = k.grid.reachable.copy()  # known floor plan, minus cells found blocked
        self.visited = np.zeros_like(self.free)  # nav cells the agent has stood in (the trajectory)
        sx, sy = k.spec.size
        n = qcfg.num_cells
        # room corner (0, 0) on a cell corner, so every nav cell is exactly (0.25 / cell)^2 map cells
        ox = -round((qcfg.extent - sx) / 2 / qcfg.cell) * qcfg.cell
        oy = -round((qcfg.extent - sy) / 2 / qcfg.cell) * qcfg.cell
        self.qgrid = QualityGrid(qcfg, (ox, oy), semantic_lut(k, qcfg.categories))
        ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        wx, wy = self.qgrid.cell_center(ii, jj)
        self.map_xy = (wx, wy)
        self.inside = (wx > 0) & (wx < sx) & (wy > 0) & (wy < sy)
        self.is_object = np.zeros(max(max_ids, k.num_ids), bool)
        for info in k.infos[1:]:
            self.is_object[info.id] = info.kind == "object"
        self.bank = _Bank(np.zeros(max_ids, np.int64), np.zeros((max_ids, 3)), np.zeros((max_ids, qcfg.n_bins)))
        self.misses = np.zeros(max_ids, np.int64)  # views of an object that added nothing to it
        self.mode = GLOBAL
        self.goal: tuple[int, int] | None = None
        self.goal_yaw: int | None = None
        self.goal_pitch: int | None = None
        self.planner: DStarLite | None = None
        self.nav_steps = 0
        self.nav_budget = 0
        self.after_nav = GLOBAL  # what arriving means: "roi" or "view"
        self.roi: tuple[int, int] | None = None
        self.past_rois: list[tuple[int, int]] = []
        self.batch: list[int] = []
        self.used: set = set()
        self.local_steps = 0
        self.last_cell: tuple[int, int] | None = None
        self.pending_move: tuple[int, int] | None = None
        # logs (tests, docs): ROI goals with whether they were reached; views taken; mode per step
        self.roi_log: list[dict] = []
        self.views: list[Viewpoint] = []
        self.modes: list[str] = []
        # the macro env (imap.scanbot.global_env) sets the next ROI goal and waits for the policy to ask
        self.forced_goal: tuple[int, int] | None = None
        self.awaiting_roi = False


# --------------------------------------------------------------------------- the policy
class AutoscanPolicy(GridWalkingPolicy):
    """ScanBot's hierarchical autoscan agent (global ROI -> D* Lite -> local NBV loop), per env.

    Args:
        env: the (transformed) :class:`~imap.envs.KitchenEnv` it acts in.
        seed: seed of its generator (ties and the fallback wander).
        config: an :class:`AutoscanConfig` or a mapping of its fields.
        global_checkpoint: a checkpoint of :mod:`imap.scanbot.train_global`; ``None``: the frontier
            heuristic picks the ROIs.
        interact: greedy ``take``/``put`` as the ``frontier`` baseline (ScanBot itself only scans).

    Examples:
        >>> from imap.eval import Job, resolve_policy, run_job                                 # doctest: +SKIP
        >>> out = run_job(Job(resolve_policy("autoscan"), "tiny_kitchen", 1, 40, seed=0))      # doctest: +SKIP
        >>> out["position_coverage"].shape                                                      # doctest: +SKIP
        (1, 40)
    """

    name = "autoscan"

    def __init__(self, env, seed: int, config: AutoscanConfig | Mapping[str, Any] | None = None,
                 global_checkpoint: str | None = None, interact: bool = False):
        super().__init__(env, seed)
        self.cfg = config if isinstance(config, AutoscanConfig) else AutoscanConfig.from_mapping(config)
        self.qcfg = self.cfg.map_config()
        wcfg = self.base.cfg
        self.look_deg = float(wcfg.look_deg)
        self.pitch_range = (int(round(wcfg.pitch_min_deg / wcfg.look_deg)), int(round(wcfg.pitch_max_deg / wcfg.look_deg)))
        self.scan_pitch = int(round(self.cfg.scan_pitch_deg / wcfg.look_deg))
        cam = wcfg.camera
        self.eye_height = float(cam.eye_height)
        self.fovx_deg = math.degrees(2 * math.atan(math.tan(math.radians(cam.fovy_deg) / 2) * cam.width / cam.height))
        self.interact = bool(interact) and "take" in self.a
        self.rng = np.random.default_rng(int(seed))
        self.global_net = None
        if global_checkpoint is not None:
            self.global_net = load_global_policy(global_checkpoint)
        self.state: list[_EnvState] = []
        self._rays: dict = {}
        self.macro = False  # True inside GlobalScanEnv: ROI goals come from its actions only

    def reset(self) -> None:
        self.state = [_EnvState(w, self.cfg, self.qcfg, self.base.cfg.max_ids) for w in self.base.worlds]

    def act(self, td) -> torch.Tensor:
        self.observe_td(td)
        return self.decide(td)

    def observe_td(self, td) -> None:
        """Integrate the observation of every env (once per low-level step)."""
        depth = td.get(keys.DEPTH).numpy()
        inst = td.get(keys.INSTANCE).numpy()
        K = td.get(keys.K).numpy().astype(np.float64)
        T = td.get(keys.T_WORLD_CAM).numpy().astype(np.float64)
        held = td.get(keys.HELD_OBJECT).reshape(-1).numpy()
        for i in range(self.n):
            self.observe(self.state[i], depth[i, 0], inst[i, 0], K[i], T[i], int(held[i]))

    def decide(self, td) -> torch.Tensor:
        """The state machines' actions ``(n,)`` for the (already observed) ``td``."""
        mask = td.get(keys.ACTION_MASK).numpy()
        held = td.get(keys.HELD_OBJECT).reshape(-1).numpy()
        out = np.empty(self.n, dtype=np.int64)
        for i, world in enumerate(self.base.worlds):
            st = self.state[i]
            out[i] = self._act_one(world, st, mask[i], int(held[i]))
            st.modes.append(LOCAL if st.mode == NAVIGATE and st.after_nav == "view" else st.mode)
        return torch.from_numpy(out)

    # ------------------------------------------------------------------ perception
    def observe(self, st: _EnvState, depth, inst, K, T, held: int = 0) -> None:
        """Integrate one frame into the quality map and the object bank."""
        st.qgrid.integrate(depth, inst, K, T, held)
        H, W = depth.shape
        key = (H, W, K.tobytes())
        if key not in self._rays:
            rows, cols = np.arange(1, H, 2), np.arange(1, W, 2)
            u, v = np.meshgrid(cols, rows)
            rays = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
            self._rays[key] = (rows, cols, rays.reshape(-1, 3))
        rows, cols, rays = self._rays[key]
        ids = inst[np.ix_(rows, cols)].reshape(-1).astype(np.int64)
        z = depth[np.ix_(rows, cols)].reshape(-1).astype(np.float64)
        ok = (z > 0) & (ids > 0) & (ids < st.is_object.size) & (ids != held)
        ok[ok] = st.is_object[ids[ok]]
        if not ok.any():
            return
        ids, z, rays = ids[ok], z[ok], rays[ok]
        pts = (rays * z[:, None]) @ T[:3, :3].T + T[:3, 3]
        b = st.bank
        np.add.at(b.counts, ids, 1)
        np.add.at(b.sums, ids, pts)
        diff = T[:3, 3] - pts
        q = quality_score(np.linalg.norm(diff, axis=1), self.qcfg.d_best, self.qcfg.d_max)
        bins = view_bin(diff[:, 0], diff[:, 1], self.qcfg.n_bins)
        np.maximum.at(b.bins, (ids, bins), q)

    def filled_bins(self, st: _EnvState, o: int) -> int:
        """View-direction bins of object ``o`` seen with quality >= ``bin_quality``."""
        return int((st.bank.bins[o] >= self.cfg.bin_quality).sum())

    def scanned(self, st: _EnvState, o: int) -> bool:
        return self.filled_bins(st, o) >= self.cfg.scanned_bins

    def unscanned_objects(self, st: _EnvState) -> list[int]:
        """Bank objects (seen enough) that are neither scanned nor stopped."""
        seen = np.flatnonzero(st.bank.counts >= self.cfg.min_pixels)
        return [int(o) for o in seen if o not in st.bank.done and not self.scanned(st, int(o))]

    # ------------------------------------------------------------------ the state machine
    def _act_one(self, world, st: _EnvState, mask: np.ndarray, held: int) -> int:
        cell = self.grid_cell(world)
        if st.pending_move is not None:  # the last action was move_ahead: did it arrive?
            if cell != st.pending_move and cell == st.last_cell:
                self._block(st, st.pending_move)
            st.pending_move = None
        st.last_cell = cell
        if 0 <= cell[0] < st.visited.shape[0] and 0 <= cell[1] < st.visited.shape[1]:
            st.visited[cell] = True
        if self.interact:
            if mask[self.a["take"]] and not held and not world.interacted[world.targets["take"]]:
                return self.a["take"]
            if mask[self.a["put"]] and held:
                return self.a["put"]
        for _ in range(8):  # state changes within one step (bounded: no endless loop)
            if st.mode == GLOBAL and not self._global(world, st, cell):
                break
            if st.mode == NAVIGATE:
                act = self._navigate(world, st, cell, mask)
                if act is not None:
                    if st.after_nav == "view":
                        st.local_steps += 1
                    return act
                self._arrived(world, st, cell)
            if st.mode == LOCAL and not self._local(world, st, cell):
                st.mode = GLOBAL
        # nothing left to do anywhere: wander
        return int(self.rng.choice([self.a["move_ahead"], self.a["rotate_left"], self.a["rotate_right"]]))

    def grid_heading(self, world) -> int:
        return world.agent.yaw_steps % self.n_yaw

    def grid_cell(self, world) -> tuple[int, int]:
        return world.kitchen.grid.cell_of(world.agent.x, world.agent.y)

    def _block(self, st: _EnvState, c: tuple[int, int]) -> None:
        if st.free[c]:
            st.free[c] = False
            if st.planner is not None:
                st.planner.update_cells([c], False)

    # -- GLOBAL
    def _global(self, world, st: _EnvState, cell) -> bool:
        """Pick an ROI goal and start navigating to it; False when there is none."""
        goal = None
        if st.forced_goal is not None or self.macro:  # driven by GlobalScanEnv: its action is the ROI
            goal, st.forced_goal = st.forced_goal, None
            if goal is None:
                st.awaiting_roi = True
                return False
            st.roi, st.awaiting_roi = goal, False
            st.past_rois.append(goal)
            st.roi_log.append({"goal": goal, "step": len(st.modes), "reached": False, "kind": "macro"})
            self._go(st, cell, goal, None, None, after="roi")
            return True
        if self.global_net is not None:
            goal = choose_roi_learned(self, world, st)
        kind = "learned" if goal is not None else "frontier"
        if goal is None:
            goal = self._choose_roi(st, cell)
        if goal is None:  # the map is explored and scanned: visit the nearest cell not stood in yet
            goal, kind = self._nearest_unvisited(st, cell), "unvisited"
        if goal is None:
            return False  # stays GLOBAL: the caller wanders
        yaw = self.grid_heading(world) if kind == "unvisited" else None  # no look-around on a mere visit
        st.roi = goal
        st.past_rois.append(goal)
        st.roi_log.append({"goal": goal, "step": len(st.modes), "reached": False, "kind": kind})
        self._go(st, cell, goal, yaw, None, after="roi")
        return True

    def roi_scores(self, st: _EnvState, cell) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(utility, path length, score) per nav cell; score 0 where not a candidate."""
        util = roi_utility(self, st)
        dist = bfs_distances(st.free, cell)
        cand = st.free & np.isfinite(dist) & (util >= self.cfg.min_utility)
        if st.past_rois:
            ii, jj = np.meshgrid(np.arange(st.free.shape[0]), np.arange(st.free.shape[1]), indexing="ij")
            r = self.cfg.roi_exclusion / NAV_CELL
            for g in st.past_rois:
                cand &= (ii - g[0]) ** 2 + (jj - g[1]) ** 2 > r * r
        score = np.where(cand, util / (np.where(np.isfinite(dist), dist, 0.0) + self.cfg.dist_offset), 0.0)
        return util, dist, score

    def _choose_roi(self, st: _EnvState, cell) -> tuple[int, int] | None:
        """The frontier heuristic: the candidate cell of largest utility / (distance + offset)."""
        _, _, score = self.roi_scores(st, cell)
        if score.max() <= 0:
            return None
        return tuple(int(v) for v in np.unravel_index(int(np.argmax(score)), score.shape))

    @staticmethod
    def _nearest_unvisited(st: _EnvState, cell) -> tuple[int, int] | None:
        dist = bfs_distances(st.free, cell)
        d = np.where(st.free & ~st.visited & np.isfinite(dist), dist, np.inf)
        if not np.isfinite(d).any():
            return None
        return tuple(int(v) for v in np.unravel_index(int(np.argmin(d)), d.shape))

    # -- NAVIGATE
    def _go(self, st: _EnvState, cell, goal, yaw, pitch, after: str) -> None:
        st.goal, st.goal_yaw, st.goal_pitch, st.after_nav = goal, yaw, pitch, after
        st.planner = DStarLite(st.free, cell, goal)
        n = len(st.planner.path())
        st.nav_steps, st.nav_budget = 0, 2 * n + 12 + self.cfg.nav_slack
        st.mode = NAVIGATE

    def _navigate(self, world, st: _EnvState, cell, mask) -> int | None:
        """The next action towards (goal, yaw, pitch); ``None`` on arrival (or when the goal is abandoned)."""
        a = world.agent
        st.nav_steps += 1
        if st.nav_steps > st.nav_budget:
            st.goal = None
            return None
        heading = a.yaw_steps % self.n_yaw
        for _ in range(6):
            if cell == st.goal:
                break
            if st.planner.start != cell:
                st.planner.move_to(cell)
            path = st.planner.path()
            if len(path) < 2:
                st.goal = None
                return None
            if a.pitch_steps != self.scan_pitch:
                act = self._look_towards(a.pitch_steps, self.scan_pitch, mask)
                if act is not None:
                    return act
            nxt = path[1]
            h = HEADINGS.index((nxt[0] - cell[0], nxt[1] - cell[1])) * self.quarter
            if heading != h:
                return self._turn_towards(heading, h)
            if not mask[self.a["move_ahead"]]:  # the collision check disagrees with the grid: replan
                self._block(st, nxt)
                continue
            st.pending_move = nxt
            return self.a["move_ahead"]
        else:
            st.goal = None
            return None
        if st.goal_yaw is None and st.after_nav == "roi":
            st.goal_yaw = self._best_look_heading(st, world)
        if st.goal_yaw is not None and heading != st.goal_yaw:
            return self._turn_towards(heading, st.goal_yaw)
        target_pitch = self.scan_pitch if st.goal_pitch is None else st.goal_pitch
        if a.pitch_steps != target_pitch:
            act = self._look_towards(a.pitch_steps, target_pitch, mask)
            if act is not None:
                return act
        return None

    def _arrived(self, world, st: _EnvState, cell) -> None:
        reached = st.goal is not None
        if st.after_nav == "roi":
            if st.roi_log:
                st.roi_log[-1]["reached"] = reached
            st.mode, st.batch, st.local_steps = LOCAL, [], 0
        else:  # a viewpoint: the observation integrated at this call is the view
            st.mode = LOCAL
            v = st.views[-1] if st.views else None
            if v is not None and self.filled_bins(st, v.target) <= v.before:
                st.misses[v.target] += 1  # occluded, or a poor centroid: give up after max_misses
                if st.misses[v.target] >= self.cfg.max_misses:
                    st.bank.done.add(v.target)
        st.goal = None

    def _best_look_heading(self, st: _EnvState, world) -> int:
        """The heading whose cone (+-45 degrees, up to look_range) holds the most unexplored map cells."""
        a = world.agent
        wx, wy = st.map_xy
        explored = st.qgrid.values[:, st.qgrid.channel("exploration")].reshape(wx.shape) > 0
        dx, dy = wx - a.x, wy - a.y
        sel = st.inside & ~explored & (dx ** 2 + dy ** 2 <= self.cfg.look_range ** 2)
        if not sel.any():
            return a.yaw_steps % self.n_yaw
        ang = np.arctan2(dy[sel], dx[sel])
        step = 2 * math.pi / self.n_yaw
        counts = [int((np.abs((ang - h * step + math.pi) % (2 * math.pi) - math.pi) <= math.pi / 4).sum())
                  for h in range(self.n_yaw)]
        cur = a.yaw_steps % self.n_yaw
        return max(range(self.n_yaw), key=lambda h: (counts[h], -min((h - cur) % self.n_yaw, (cur - h) % self.n_yaw)))

    # -- LOCAL
    def _local(self, world, st: _EnvState, cell) -> bool:
        """Choose and start the next view (True: navigating to it); False: STOP, back to GLOBAL."""
        cfg = self.cfg
        dist = bfs_distances(st.free, cell)
        while st.local_steps < cfg.local_steps:
            st.batch = [o for o in st.batch if not self.scanned(st, o)]
            if not st.batch:
                st.batch = self._next_batch(st)
                if not st.batch:
                    return False
            objs = {o: st.bank.centroid(o) for o in st.batch}
            cands = candidate_viewpoints(
                st.free, objs, {o: st.bank.bins[o] for o in st.batch}, cfg, self.n_yaw, self.look_deg,
                self.pitch_range, self.eye_height, self.fovx_deg, self.qcfg.d_best, self.qcfg.d_max, st.used)
            v = select_viewpoint(cands, dist, world.agent.yaw_steps % self.n_yaw, self.n_yaw, cfg.nearest)
            if v is None:  # STOP for this batch: no feasible viewpoint left
                st.bank.done.update(st.batch)
                st.batch = []
                continue
            v.before = self.filled_bins(st, v.target)
            st.views.append(v)
            st.used.add((v.cell, v.yaw_steps))  # feasibility mask: a view is taken once
            self._go(st, cell, v.cell, v.yaw_steps, v.pitch_steps, after="view")
            return True
        return False

    def _next_batch(self, st: _EnvState) -> list[int]:
        """Up to ``k`` unscanned bank objects within ``roi_radius`` of the ROI, nearest first."""
        if st.roi is None:
            return []
        rx, ry = (st.roi[0] + 0.5) * NAV_CELL, (st.roi[1] + 0.5) * NAV_CELL
        near = []
        for o in self.unscanned_objects(st):
            c = st.bank.centroid(o)
            d = math.hypot(c[0] - rx, c[1] - ry)
            if d <= self.cfg.roi_radius:
                near.append((d, o))
        return [o for _, o in sorted(near)[: self.cfg.k]]

    # ------------------------------------------------------------------ primitives
    def _look_towards(self, pitch: int, target: int, mask) -> int | None:
        name = "look_down" if target > pitch else "look_up"
        return self.a[name] if mask[self.a[name]] else None


def roi_utility(policy: AutoscanPolicy, st: _EnvState) -> np.ndarray:
    """ROI utility of every nav cell ``(nx, ny)``: ``w_unexplored`` x unexplored map cells (inside the
    room) + ``w_quality`` x obstacle cells of best view quality < ``bin_quality``, both summed over the
    ``window`` around the cell, + ``w_object`` x unscanned bank objects within ``roi_radius``."""
    cfg, g = policy.cfg, st.qgrid
    n = g.n
    vals = g.values.reshape(n, n, -1)
    explored = vals[..., g.channel("exploration")] > 0
    qbest = vals[..., g.quality_channels].max(-1)
    lowq = (vals[..., g.channel("obstacle")] > 0) & (qbest < cfg.bin_quality) & st.inside
    per = cfg.w_unexplored * (st.inside & ~explored) + cfg.w_quality * lowq
    r = int(round(cfg.window / g.cell))
    win = box_sum(per, r)
    nx, ny = st.free.shape
    ci, cj = g.world_to_cell((np.arange(nx) + 0.5) * NAV_CELL, (np.arange(ny) + 0.5) * NAV_CELL)
    ci, cj = np.clip(ci, 0, n - 1), np.clip(cj, 0, n - 1)
    util = win[np.ix_(ci, cj)]
    objs = policy.unscanned_objects(st)
    if objs:
        C = np.stack([st.bank.centroid(o)[:2] for o in objs])
        X, Y = np.meshgrid((np.arange(nx) + 0.5) * NAV_CELL, (np.arange(ny) + 0.5) * NAV_CELL, indexing="ij")
        d2 = (X[..., None] - C[:, 0]) ** 2 + (Y[..., None] - C[:, 1]) ** 2
        util = util + cfg.w_object * (d2 <= cfg.roi_radius ** 2).sum(-1)
    return util
