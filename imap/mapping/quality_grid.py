"""The top-down map of ScanBot's agent (Cao et al., SIGGRAPH 2023) as a plain numpy data structure:
what one env has seen, and how well. No torch, no SAPIEN: :class:`imap.transforms.QualityMap` is the
TorchRL transform over it, and the ScanBot agent (:mod:`imap.scanbot`) keeps its own grids.

Every frame's measured points (``depth`` back-projected with ``K`` and moved to the world with
``T_world_cam``, every ``stride``-th pixel: the points the TSDF mapper fuses) are accumulated
into a 2-D allocentric grid of ``cell`` metres over ``extent`` x ``extent`` metres. The grid
has ``C = 2 + (C_s + 1) + 1 + C_q`` channels, all in [0, 1]:

=====================  ==========================================================================
channel                value of a cell
=====================  ==========================================================================
``exploration``        1 when any point at height <= ``explore_max_height`` fell in it (floor
                       included; the ceiling is not)
``obstacle``           ``clip((c / c_max)^2, 0, 1)``, ``c`` = points within ``height_band`` in it
``sem_<Category>``     1 when a point within ``height_band`` of that furniture category fell in it
                       (one channel per entry of ``categories``; doors and drawers count as their
                       fixture; ``Room`` = the walls)
``sem_others``         the same for every other id (movable objects, uncategorised fixtures)
``trajectory``         ``1 - k / n_traj`` when the camera was over the cell ``k`` steps ago
                       (newest visit counts; 0 after ``n_traj`` steps)
``quality_<b>``        ``max`` over the band points seen *from* direction bin ``b`` of
                       ``q(d) = clip((d_max - d) / (d_max - d_best), 0, 1)``, ``d`` = 3-D distance
                       camera-point
=====================  ==========================================================================

Conventions:
    * Full map ``(C, nx, ny)``: index ``[c, i, j]``, ``i`` along world x, ``j`` along world y; cell
      ``(i, j)`` spans ``origin + [i, i + 1) * cell`` x ``[j, j + 1) * cell``. The origin is fixed
      at each reset: the map is centred on the kitchen's room (``center="room"``; the room corner
      ``(0, 0)`` then lies at a cell centre, so walls fill one cell) or on the camera at reset
      (``center="start"``). Points outside the map are dropped.
    * Direction bins: the angle of the *viewing direction* (point -> camera) in the xy plane,
      ``atan2(cam_y - p_y, cam_x - p_x)``; bin ``b`` is centred on ``b * 2pi / n_bins`` (bin 0:
      seen from +x, bin ``n_bins / 4``: seen from +y), i.e. ``b = floor(angle / w + 1/2) mod n_bins``.
    * Crop (:meth:`QualityGrid.crop`, the transform's ``quality_map``) float32
      ``(C, crop_size, crop_size)``: an egocentric crop of
      ``crop`` metres (``res = crop / crop_size`` m per pixel), nearest-neighbour sampled, the camera
      at the centre and its heading **up** (row 0 is ahead, column ``crop_size - 1`` is to its
      right); outside the map reads 0. Pixel ``(r, c)`` samples the cell under the world point
      ``p + f * heading + s * right`` with ``f = (crop_size / 2 - r - 0.5) * res`` and
      ``s = (c + 0.5 - crop_size / 2) * res``. When ``res > cell`` a pixel is the max over
      ``k x k`` evenly spaced samples, ``k = ceil(res / cell)``, so one-cell lines survive.
    * Pixels of the carried object (``held_object``) are left out (it travels with the camera).
    * The map only accumulates: an object moved or a door opened leaves its old points behind.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from imap.geometry import pixel_rays

#: Fixture categories of :mod:`imap.sim.fixtures` (``Room`` is the shell), plus ``Object`` (movable).
SEMANTIC_CATEGORIES = ("Room", "Cabinet", "Sink", "Stove", "Fridge", "DiningTable", "Chair", "Stool", "Shelf",
                       "Object")
_DEFAULT_CATEGORIES = SEMANTIC_CATEGORIES[:-1]
_CENTERS = ("room", "start")
_NEVER = np.iinfo(np.int64).min // 2  # "never visited" in the trajectory's step table


@dataclass
class QualityMapConfig:
    """Settings of a :class:`QualityGrid` and the ``QualityMap`` transform (cell and crop sizes for our
    3-9 m kitchens).

    ScanBot uses 5 cm cells over 36 m and a 12 m crop at 240 x 240; our rooms are smaller.
    """

    cell: float = 0.1
    """Cell size of the full (allocentric) map (m)."""
    extent: float = 12.0
    """Side of the square full map (m); ``nx = ny = ceil(extent / cell)``."""
    center: Literal["room", "start"] = "room"
    """Centre of the full map at each reset: the kitchen's room (ground truth) or the camera."""
    crop: float = 6.0
    """Side of the egocentric output crop (m)."""
    crop_size: int = 64
    """Output crop size in pixels (``crop / crop_size`` m per pixel)."""
    d_best: float = 1.5
    """Viewing distance (m) up to which a point scores quality 1."""
    d_max: float = 3.0
    """Viewing distance (m) from which a point scores 0 (linear in between)."""
    c_max: float = 10.0
    """Band points in a cell for obstacle value 1 (``(c / c_max)^2``; counts grow with ``1 / stride^2``)."""
    n_traj: int = 20
    """Trajectory length: positions older than this many steps are gone."""
    stride: int = 2
    """Use every ``stride``-th pixel in both directions (1 = all pixels)."""
    height_band: tuple[float, float] = (0.1, 1.8)
    """World heights (m above the floor) of the points that count as obstacle, semantics and quality."""
    explore_max_height: float = 2.0
    """Points above this height (the ceiling, the top of the walls) do not mark a cell explored."""
    n_bins: int = 8
    """Quality channels ``C_q``: viewing-direction bins over 2 pi."""
    categories: tuple[str, ...] = _DEFAULT_CATEGORIES
    """Semantic channels, one per category (of :data:`SEMANTIC_CATEGORIES`); the rest go to ``others``."""

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field and its allowed values."""

        def num(name, lo=None, lo_open=True):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"quality map {name} must be a finite number, got {v!r}")
            if lo is not None and (v <= lo if lo_open else v < lo):
                raise ValueError(f"quality map {name} must be {'>' if lo_open else '>='} {lo}, got {v!r}")

        def integer(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"quality map {name} must be an integer >= {lo}, got {v!r}")

        for name in ("cell", "extent", "crop", "d_max", "c_max"):
            num(name, 0.0)
        num("d_best", 0.0, lo_open=False)
        num("explore_max_height")
        if self.d_best >= self.d_max:
            raise ValueError(f"quality map needs 0 <= d_best < d_max, got d_best={self.d_best}, d_max={self.d_max}")
        if self.extent / self.cell > 4096:
            raise ValueError(f"quality map extent / cell must be <= 4096 cells, got {self.extent} / {self.cell}")
        for name in ("crop_size", "n_traj", "stride", "n_bins"):
            integer(name, 1)
        if self.center not in _CENTERS:
            raise ValueError(f"quality map center must be one of {_CENTERS}, got {self.center!r}")
        band = self.height_band
        numbers = isinstance(band, (tuple, list)) and len(band) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in band)
        if not numbers or band[0] >= band[1]:
            raise ValueError(f"quality map height_band must be a pair (lo, hi) with lo < hi (m), got {band!r}")
        cats = self.categories
        if isinstance(cats, str) or not isinstance(cats, (tuple, list)):
            raise ValueError(f"quality map categories must be a list of names from {SEMANTIC_CATEGORIES}, got {cats!r}")
        bad = [c for c in cats if c not in SEMANTIC_CATEGORIES]
        if bad:
            raise ValueError(f"unknown quality map categories {bad}; allowed: {', '.join(SEMANTIC_CATEGORIES)}")
        if len(set(cats)) != len(cats):
            raise ValueError(f"quality map categories must be unique, got {list(cats)}")

    @property
    def channel_names(self) -> tuple[str, ...]:
        """The names of the ``C`` channels, in order."""
        return (("exploration", "obstacle") + tuple(f"sem_{c}" for c in self.categories) + ("sem_others", "trajectory")
                + tuple(f"quality_{b}" for b in range(self.n_bins)))

    @property
    def num_cells(self) -> int:
        """Cells per side of the full map."""
        return int(math.ceil(self.extent / self.cell - 1e-9))


def quality_map_config(cfg: QualityMapConfig | Mapping[str, Any] | None = None) -> QualityMapConfig:
    """A validated :class:`QualityMapConfig` from a dataclass or a mapping (unknown keys raise ``ValueError``)."""
    if isinstance(cfg, QualityMapConfig):
        out = dataclasses.replace(cfg)
    else:
        from imap.config import dataclass_options

        out = QualityMapConfig(**dataclass_options(QualityMapConfig, cfg, "quality map"))
    if isinstance(out.categories, list):
        out.categories = tuple(out.categories)
    if isinstance(out.height_band, list):
        out.height_band = tuple(out.height_band)
    out.validate()
    return out


def quality_score(d: np.ndarray, d_best: float, d_max: float) -> np.ndarray:
    """``q(d)``: 1 up to ``d_best``, linear down to 0 at ``d_max``, 0 beyond."""
    return np.clip((d_max - np.asarray(d, np.float64)) / (d_max - d_best), 0.0, 1.0)


def view_bin(dx: np.ndarray, dy: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin of the xy direction ``(dx, dy)`` (point -> camera): bin ``b`` is centred on ``b * 2pi / n_bins``."""
    a = np.arctan2(dy, dx)
    return np.floor(a * (n_bins / (2 * np.pi)) + 0.5).astype(np.int64) % n_bins


def heading_of(T_world_cam: np.ndarray) -> float:
    """Yaw (rad about +z, 0 = +x) of an OpenCV camera pose: from its x axis (right), valid at any pitch."""
    return float(np.arctan2(T_world_cam[0, 0], -T_world_cam[1, 0]))


class QualityGrid:
    """The map of one env, in numpy (no torch, no SAPIEN): accumulate frames, read the map or a crop.

    Args:
        config: map settings.
        origin: world ``(x, y)`` of the corner of cell ``(0, 0)``.
        category_lut: ``lut[id]`` = semantic channel of instance id (``0 .. C_s - 1``; ``C_s`` =
            ``others``; ``-1`` = none). Ids beyond it count as ``others``; ``None``: all ``others``.

    Examples:
        >>> import numpy as np
        >>> g = QualityGrid(QualityMapConfig(extent=4.0), origin=(0.0, 0.0))
        >>> T = np.eye(4); T[:3, :3] = [[0, 0, -1], [1, 0, 0], [0, -1, 0]]; T[:3, 3] = [1.05, 2.05, 1.0]
        >>> K = np.array([[10.0, 0, 10], [0, 10, 10], [0, 0, 1]])
        >>> g.integrate(np.full((20, 20), 0.8), np.ones((20, 20), int), K, T)   # a wall 0.8 m ahead
        >>> m = g.full_map()
        >>> m.shape, np.unique(np.argwhere(m[0] > 0)[:, 0]).tolist()   # channel 0: exploration; rows i
        ((21, 40, 40), [2])
    """

    def __init__(self, config: QualityMapConfig, origin: Sequence[float] = (0.0, 0.0),
                 category_lut: np.ndarray | None = None):
        self.cfg = config
        self.n = config.num_cells
        self.n_sem = len(config.categories) + 1
        self._traj = 2 + self.n_sem  # channel of the trajectory; the quality bins follow it
        # every channel but the trajectory, per cell (a crop is then one row gather); the trajectory
        # is computed when read, from the step of each cell's newest visit
        self.values = np.zeros((self.n * self.n, self.num_channels), dtype=np.float32)
        self.counts = np.zeros(self.n * self.n, dtype=np.int64)
        self.last_visit = np.full(self.n * self.n, _NEVER, dtype=np.int64)
        self.steps = 0  # frames integrated this episode
        self._rays: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        res = config.crop / config.crop_size
        # k x k samples per crop pixel (max over them) when a pixel is coarser than a cell, so that
        # a one-cell line (a wall, the trajectory) cannot fall between the samples
        k = max(1, math.ceil(res / config.cell - 1e-9))
        sub = ((np.arange(k) + 0.5) / k - 0.5) * res
        f = ((config.crop_size / 2 - np.arange(config.crop_size) - 0.5) * res)[:, None] - sub[None, :]
        f = f.reshape(-1)  # (size * k,): rows, then their sub-rows
        self._sub = k
        self._ego_f, self._ego_s = f[:, None], -f[None, :]  # forward (per row), right (per column)
        self.reset(origin, category_lut)

    @property
    def num_channels(self) -> int:
        return 2 + self.n_sem + 1 + self.cfg.n_bins

    def channel(self, name: str) -> int:
        """Index of channel ``name`` (one of ``cfg.channel_names``) in :attr:`values` and the maps."""
        try:
            return self.cfg.channel_names.index(name)
        except ValueError:
            raise KeyError(f"no quality map channel {name!r}; channels: {', '.join(self.cfg.channel_names)}") from None

    @property
    def quality_channels(self) -> slice:
        """The ``n_bins`` view-quality channels (``quality_0`` ...), in bin order."""
        return slice(self.channel("quality_0"), self.channel("quality_0") + self.cfg.n_bins)

    @property
    def cell(self) -> float:
        return self.cfg.cell

    def reset(self, origin: Sequence[float], category_lut: np.ndarray | None = None) -> None:
        """Clear the map and set its origin and id -> semantic channel table."""
        self.origin = (float(origin[0]), float(origin[1]))
        self.lut = None if category_lut is None else np.asarray(category_lut, dtype=np.int64)
        self.values[:] = 0.0
        self.counts[:] = 0
        self.last_visit[:] = _NEVER
        self.steps = 0

    # ------------------------------------------------------------------ geometry
    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Integer cell ``(i, j)`` of world points (may be outside ``[0, n)``)."""
        c = self.cfg.cell
        return (np.floor((np.asarray(x) - self.origin[0]) / c).astype(np.int64),
                np.floor((np.asarray(y) - self.origin[1]) / c).astype(np.int64))

    def cell_center(self, i, j) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` of the centre of cell ``(i, j)``."""
        c = self.cfg.cell
        return self.origin[0] + (np.asarray(i) + 0.5) * c, self.origin[1] + (np.asarray(j) + 0.5) * c

    def _flat(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        i, j = self.world_to_cell(x, y)
        ok = (i >= 0) & (i < self.n) & (j >= 0) & (j < self.n)
        return i * self.n + j, ok

    def _ray_table(self, H: int, W: int, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sampled rows, columns and their camera rays ``(N, 3)`` (z = 1), cached per image size and ``K``."""
        s = self.cfg.stride
        key = (H, W, s, K.tobytes())
        if key not in self._rays:
            rows, cols = np.arange(s // 2, H, s), np.arange(s // 2, W, s)
            u, v = np.meshgrid(cols, rows)
            rays = np.stack([*pixel_rays(K, v, u), np.ones(u.shape)], -1)
            self._rays[key] = (rows, cols, rays.reshape(-1, 3))
        return self._rays[key]

    # ------------------------------------------------------------------ accumulation
    def integrate(self, depth: np.ndarray, instance: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                  held_object: int = 0) -> None:
        """Add one frame: ``depth`` (H, W) metres along z (0 = none), ``instance`` (H, W), ``K``, ``T_world_cam``."""
        depth, instance = np.asarray(depth), np.asarray(instance)
        K, T = np.asarray(K, np.float64), np.asarray(T_world_cam, np.float64)
        rows, cols, rays = self._ray_table(depth.shape[-2], depth.shape[-1], K)
        z = depth[np.ix_(rows, cols)].reshape(-1).astype(np.float64)
        ids = instance[np.ix_(rows, cols)].reshape(-1)
        keep = z > 0
        if held_object:
            keep &= ids != held_object
        z, ids, rays = z[keep], ids[keep], rays[keep]
        pts = (rays * z[:, None]) @ T[:3, :3].T + T[:3, 3]
        self.add_points(pts, T[:3, 3], ids)
        self.add_position(T[0, 3], T[1, 3])

    def add_points(self, points: np.ndarray, camera: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Add world points ``(N, 3)`` seen from the camera position ``camera`` (3,), with instance ids."""
        cfg = self.cfg
        points = np.asarray(points, np.float64).reshape(-1, 3)
        flat, ok = self._flat(points[:, 0], points[:, 1])
        h = points[:, 2]
        self.values[flat[ok & (h <= cfg.explore_max_height)], 0] = 1.0
        band = ok & (h >= cfg.height_band[0]) & (h <= cfg.height_band[1])
        if not band.any():
            return
        fb, pb = flat[band], points[band]
        touched, add = np.unique(fb, return_counts=True)
        self.counts[touched] += add
        self.values[touched, 1] = np.minimum((self.counts[touched] / cfg.c_max) ** 2, 1.0)
        if ids is None or self.lut is None:
            sem = np.full(fb.shape, self.n_sem - 1)
        else:
            ib = np.asarray(ids).reshape(-1)[band].astype(np.int64)
            inside = (ib >= 0) & (ib < self.lut.size)
            sem = np.where(inside, self.lut[np.where(inside, ib, 0)], self.n_sem - 1)
        has = sem >= 0
        self.values[fb[has], 2 + sem[has]] = 1.0
        cam = np.asarray(camera, np.float64)
        diff = cam - pb
        q = quality_score(np.sqrt(np.einsum("ij,ij->i", diff, diff)), cfg.d_best, cfg.d_max).astype(np.float32)
        seen = q > 0
        b = view_bin(diff[seen, 0], diff[seen, 1], cfg.n_bins)
        C = self.values.shape[1]
        np.maximum.at(self.values.reshape(-1), fb[seen] * C + (self._traj + 1) + b, q[seen])  # 1-D: numpy's fast path

    def add_position(self, x: float, y: float) -> None:
        """Append the camera position of this step to the trajectory (one call per frame)."""
        flat, ok = self._flat(np.array([x]), np.array([y]))
        if ok[0]:
            self.last_visit[flat[0]] = self.steps
        self.steps += 1

    # ------------------------------------------------------------------ reading
    def _channels(self, flat: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """The channel values at flat cell indices ``(M,)`` (0 where not ``ok``), float32 ``(M, C)``."""
        idx = np.where(ok, flat, 0)
        out = self.values[idx]
        age = (self.steps - 1) - self.last_visit[idx]
        out[:, self._traj] = np.clip(1.0 - age / self.cfg.n_traj, 0.0, 1.0)
        out[~ok] = 0.0
        return out

    def full_map(self) -> np.ndarray:
        """The allocentric map, float32 ``(C, nx, ny)`` (see the module docstring for the layout)."""
        flat = np.arange(self.n * self.n)
        values = self._channels(flat, np.ones(flat.shape, dtype=bool))
        return np.ascontiguousarray(values.T).reshape(-1, self.n, self.n)

    def crop(self, x: float, y: float, yaw: float, out: np.ndarray | None = None) -> np.ndarray:
        """The egocentric crop at camera ``(x, y)`` with heading ``yaw`` (up), float32 ``(C, size, size)``.

        ``out``: an array of that shape to write it into.
        """
        c, s = math.cos(yaw), math.sin(yaw)
        f, r = self._ego_f, self._ego_s
        wx = x + f * c + r * s  # right of heading (c, s) is (s, -c)
        wy = y + f * s - r * c
        flat, ok = self._flat(wx.reshape(-1), wy.reshape(-1))
        vals = self._channels(flat, ok).T  # (C, M)
        size, k = self.cfg.crop_size, self._sub
        if out is None:
            out = np.empty((self.num_channels, size, size), dtype=np.float32)
        if k > 1:
            out[:] = vals.reshape(-1, size, k, size, k).max(axis=(2, 4))
        else:
            out[:] = vals.reshape(-1, size, size)
        return out


def semantic_lut(kitchen, categories: Sequence[str]) -> np.ndarray:
    """``lut[id]`` = semantic channel of each instance id of a :class:`~imap.sim.kitchen.Kitchen`.

    A door or drawer (``kind == "part"``) takes its fixture's category (``"cabinet_3/door0"`` is a
    ``Cabinet``); movable objects are ``Object``; anything not in ``categories`` is ``others``
    (channel ``len(categories)``); id 0 ("nothing") is -1.
    """
    index = {c: k for k, c in enumerate(categories)}
    others = len(categories)
    lut = np.full(kitchen.num_ids, -1, dtype=np.int64)
    for info in kitchen.infos[1:]:
        if info.kind == "part":
            cat = kitchen.info(info.name.split("/")[0]).category
        elif info.kind == "object":
            cat = "Object"
        else:
            cat = info.category
        lut[info.id] = index.get(cat, others)
    return lut
