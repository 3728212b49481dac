"""QualityMap: exact cells and scores on hand-built frames (no SAPIEN), and the TorchRL contract and
ground-truth agreement on real tiny-kitchen frames (batched env, SerialEnv, Compose, partial reset)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from imap import keys
from imap.envs import KitchenEnv
from imap.sim.grid import Footprint
from imap.transforms.metrics import CoverageMetrics
from imap.keys import QUALITY_MAP
from imap.mapping.quality_grid import (SEMANTIC_CATEGORIES, QualityGrid, QualityMapConfig, heading_of,
                                       quality_map_config, quality_score, semantic_lut, view_bin)
from imap.transforms.quality_map import QualityMap

# the tiny kitchen with the scene's own placement (a quarter of the objects inside closed furniture):
# the geometry checks below were calibrated on it (with every object outside, objects on the table
# hide more of its top from the camera)
TINY = {"scenes": "tiny_kitchen", "max_steps": 40, "enclosed_fraction": None}
MOVE, LEFT, LOOK_DOWN = 0, 1, 4
CFG = QualityMapConfig()
C = len(CFG.channel_names)
TRAJ = CFG.channel_names.index("trajectory")
Q0 = CFG.channel_names.index("quality_0")


# ---------------------------------------------------------------------------------------------- helpers
def _pose(x, y, z, yaw, pitch=0.0):
    """``T_world_cam`` (OpenCV axes) of a camera at (x, y, z) with heading ``yaw`` and ``pitch`` (down > 0)."""
    c, s, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    fwd = np.array([c * cp, s * cp, -sp])
    right = np.array([s, -c, 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, np.cross(fwd, right), fwd, (x, y, z)
    return T


def _K(f, size):
    return np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])


def _points(depth, K, T):
    """Reference back-projection, one pixel at a time: world point of every pixel (H, W, 3)."""
    H, W = depth.shape
    out = np.zeros((H, W, 3))
    for v in range(H):
        for u in range(W):
            z = depth[v, u]
            pc = np.array([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z])
            out[v, u] = T[:3, :3] @ pc + T[:3, 3]
    return out


def _drive(env, actions):
    """Reset, then apply ``actions`` (ints, or callables of the last output) to every env; all outputs."""
    td = env.reset()
    outs = [td]
    for a in actions:
        a = a(td) if callable(a) else torch.full(env.batch_size, a, dtype=torch.int64)
        td = td.clone()
        td["action"] = a
        td = env.step(td)["next"]
        outs.append(td)
    return outs


def _fixture_footprints(kitchen):
    """(category, Footprint) of every fixture standing on the floor."""
    out = []
    for f in kitchen.spec.fixtures:
        if f.footprint is not None:
            T = f.T_world_fixture
            out.append((f.category, Footprint(float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0])),
                                              *f.footprint)))
    return out


def _cells(grid, channel_values):
    """World centres (x, y) of the cells where a (nx, ny) channel is > 0."""
    ij = np.argwhere(channel_values > 0)
    return grid.cell_center(ij[:, 0], ij[:, 1])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def env2():
    env = TransformedEnv(KitchenEnv(TINY, num_envs=2, seed=0), QualityMap())
    yield env
    env.close()


def _make_single(seed=3, **qm):
    return TransformedEnv(KitchenEnv(TINY, num_envs=None, seed=seed),
                          Compose(InitTracker(), QualityMap(qm), CoverageMetrics()))


# ---------------------------------------------------------------------------------------------- no SAPIEN
def test_quality_score_and_direction_bins():
    np.testing.assert_allclose(quality_score([0.0, 1.0, 1.5, 2.25, 2.7, 3.0, 5.0], 1.5, 3.0),
                               [1.0, 1.0, 1.0, 0.5, 0.2, 0.0, 0.0])
    deg = np.deg2rad([0.0, 22.4, 22.6, 90.0, 180.0, -90.0, -22.4, -22.6, 337.6])
    assert view_bin(np.cos(deg), np.sin(deg), 8).tolist() == [0, 0, 1, 2, 4, 6, 0, 7, 0]
    assert view_bin(np.array([1.0]), np.array([1.0]), 4).tolist() == [1]  # 45 deg is the edge of bins 0/1 of 4
    for yaw in np.deg2rad([0.0, 30.0, 150.0, -120.0]):
        for pitch in (0.0, 0.5, -0.4):
            assert heading_of(_pose(1, 2, 1.5, yaw, pitch)) == pytest.approx(_wrap(yaw))


def test_synthetic_wall_exact_cells_counts_semantics_and_scores():
    """A flat wall x = 0.25 seen from 0.8 m, 20 x 20 pixels, stride 1, a known id layout."""
    cfg = QualityMapConfig(extent=4.0, stride=1, categories=("Room", "Cabinet"), c_max=50.0)
    lut = np.array([-1, 0, 1])  # id 1 -> Room, id 2 -> Cabinet, id 3 (beyond) -> others
    g = QualityGrid(cfg, origin=(0.0, 0.0), category_lut=lut)
    K, T = _K(10.0, 20), _pose(1.05, 2.05, 1.0, np.pi)
    depth = np.full((20, 20), 0.8)
    inst = np.ones((20, 20), dtype=np.int32)
    inst[:, 15:] = 2
    inst[0, :] = 3
    g.integrate(depth, inst, K, T)
    m = g.full_map()
    assert m.shape == (len(cfg.channel_names), 40, 40) == (14, 40, 40)  # 2 + (2 + 1) + 1 + 8

    # reference, pixel by pixel
    P = _points(depth, K, T)
    counts = np.zeros((40, 40))
    sem = np.zeros((4, 40, 40))
    qual = np.zeros((8, 40, 40))
    for v in range(20):
        for u in range(20):
            x, y, z = P[v, u]
            i, j = int(x // 0.1), int(y // 0.1)
            assert 0.1 <= z <= 1.8
            counts[i, j] += 1
            sem[{1: 0, 2: 1, 3: 2}[inst[v, u]], i, j] = 1
            d = np.linalg.norm(T[:3, 3] - P[v, u])
            b = int(np.floor(np.arctan2(2.05 - y, 1.05 - x) / (np.pi / 4) + 0.5)) % 8
            qual[b, i, j] = max(qual[b, i, j], min(1.0, max(0.0, (3.0 - d) / 1.5)))
    np.testing.assert_array_equal(m[0], counts > 0)
    assert set(np.argwhere(m[0] > 0)[:, 0]) == {2}  # all in the column of cells x in [0.2, 0.3)
    np.testing.assert_allclose(m[1], np.minimum((counts / 50.0) ** 2, 1.0), rtol=1e-6)
    np.testing.assert_array_equal(m[2:5], sem[:3])
    np.testing.assert_allclose(m[6:], qual, rtol=1e-6)
    # spot checks by hand: y = 1.29 + 0.08 u, so cell j = 20 (y in [2.0, 2.1)) holds columns u = 9, 10
    assert counts[2, 20] == 40 and m[1, 2, 20] == pytest.approx((40 / 50) ** 2)
    assert m[6:, 2, 20].tolist() == [1.0] + [0.0] * 7  # bin 0 (seen from +x) only, d ~ 0.8 m <= d_best
    # the wall's ends are seen at ~43 deg: the low-y end (j = 12) from +x+y (bin 1), the high-y end from +x-y (bin 7)
    assert m[6:, 2, 12].tolist() == [0.0, 1.0] + [0.0] * 6 and m[6:, 2, 28].tolist() == [0.0] * 7 + [1.0]
    # trajectory: the camera's cell (10, 20) is 1, nothing else
    assert m[5, 10, 20] == 1.0 and m[5].sum() == 1.0


def test_synthetic_far_view_scores_less_and_max_keeps_the_best():
    cfg = QualityMapConfig(extent=4.0, stride=1)
    g = QualityGrid(cfg, origin=(0.0, 0.0))
    K, depth, inst = _K(100.0, 4), np.full((4, 4), 2.4), np.ones((4, 4), np.int32)
    g.integrate(depth, inst, K, _pose(2.65, 2.05, 1.0, np.pi))  # wall x = 0.25, 2.4 m away
    q = g.full_map()[Q0]
    d = np.linalg.norm(_points(depth, K, _pose(2.65, 2.05, 1.0, np.pi)) - [2.65, 2.05, 1.0], axis=-1)
    assert q[2, 20] == pytest.approx((3.0 - d.min()) / 1.5, rel=1e-5) and 0.39 < q[2, 20] < 0.41
    g.integrate(np.full((4, 4), 0.8), inst, K, _pose(1.05, 2.05, 1.0, np.pi))  # closer: better
    assert g.full_map()[Q0, 2, 20] == 1.0
    g.integrate(depth, inst, K, _pose(2.65, 2.05, 1.0, np.pi))  # far again: the max stays
    assert g.full_map()[Q0, 2, 20] == 1.0


def test_synthetic_heights_held_object_and_out_of_map():
    cfg = QualityMapConfig(extent=4.0, stride=1, categories=())
    g = QualityGrid(cfg, origin=(0.0, 0.0))
    cam = np.array([2.0, 2.0, 1.5])
    pts = np.array([[1.05, 1.05, 0.0],    # floor: explored only
                    [1.25, 1.05, 2.5],    # ceiling: nothing
                    [1.45, 1.05, 1.9],    # above the band, below explore_max_height: explored only
                    [1.65, 1.05, 1.0],    # in the band: everything
                    [9.0, 1.05, 1.0]])    # outside the map: dropped
    g.add_points(pts, cam, ids=np.ones(5, int))
    m = g.full_map()
    assert np.argwhere(m[0] > 0).tolist() == [[10, 10], [14, 10], [16, 10]]
    assert np.argwhere(m[1] > 0).tolist() == [[16, 10]] and m[1, 16, 10] == pytest.approx(0.01)
    assert np.argwhere(m[2] > 0).tolist() == [[16, 10]]  # no lut: "others"
    # the carried object's pixels are left out
    g.reset((0.0, 0.0))
    inst = np.full((4, 4), 7, np.int32)
    g.integrate(np.full((4, 4), 0.5), inst, _K(4.0, 4), _pose(2.0, 2.0, 1.0, 0.0), held_object=7)
    assert g.full_map()[[0, 1]].sum() == 0 and g.steps == 1


def test_crop_is_egocentric_heading_up():
    cfg = QualityMapConfig(extent=4.0, crop=4.0, crop_size=40, stride=1)
    g = QualityGrid(cfg, origin=(0.0, 0.0))
    g.integrate(np.full((20, 20), 0.8), np.ones((20, 20), np.int32), _K(10.0, 20), _pose(1.05, 2.05, 1.0, np.pi))
    # the wall (cells i = 2, x in [0.2, 0.3)) is 0.75-0.85 m ahead of (1.07, 2.03): row 11 only (0.1 m pixels)
    crop = g.crop(1.07, 2.03, np.pi)
    assert set(np.argwhere(crop[0] > 0)[:, 0]) == {11}
    # a point 1 m to the right of the agent shows right of the centre, on the centre row
    for yaw in (0.3, 2.0, -1.2):
        g.reset((0.0, 0.0))
        p = np.array([2.03, 1.97])
        right = np.array([math.sin(yaw), -math.cos(yaw)])
        g.add_points(np.array([[*(p + 1.0 * right), 1.0]]), np.array([*p, 1.5]))
        rc = np.argwhere(g.crop(*p, yaw)[0] > 0)
        assert rc[:, 0].min() >= 19 and rc[:, 0].max() <= 20 and rc[:, 1].min() >= 29 and rc[:, 1].max() <= 31
    # every crop pixel is the full-map cell under its world point (independent nearest sampling)
    g.reset((0.0, 0.0))
    rng = np.random.default_rng(0)
    g.add_points(rng.uniform([0, 0, 0.2], [4, 4, 1.7], (3000, 3)), np.array([2.0, 2.0, 1.5]))
    full = g.full_map()
    x, y, yaw = 1.93, 2.41, 0.7
    crop = g.crop(x, y, yaw)
    res = 0.1
    for r in range(0, 40, 3):
        for c in range(0, 40, 3):
            f, s = (20 - r - 0.5) * res, (c + 0.5 - 20) * res
            wx, wy = x + f * math.cos(yaw) + s * math.sin(yaw), y + f * math.sin(yaw) - s * math.cos(yaw)
            i, j = int(np.floor(wx / 0.1)), int(np.floor(wy / 0.1))
            want = full[:, i, j] if 0 <= i < 40 and 0 <= j < 40 else np.zeros(len(full))
            np.testing.assert_array_equal(crop[:, r, c], want)


def test_trajectory_decays_linearly():
    cfg = QualityMapConfig(extent=4.0, n_traj=4)
    g = QualityGrid(cfg, origin=(0.0, 0.0))
    for k in range(6):
        g.add_position(0.55 + 0.2 * k, 1.05)
    g.add_position(0.95, 1.05)  # back over the cell of step 2: its newest visit counts
    t = g.full_map()[cfg.channel_names.index("trajectory")]
    # steps 0..6 at cells i = 5, 7, 9, 11, 13, 15, 9; the last 4 positions are steps 3..6
    assert {int(i): float(t[i, 10]) for i in np.flatnonzero(t[:, 10])} == {11: 0.25, 13: 0.5, 15: 0.75, 9: 1.0}
    assert t.sum() == 2.5


@pytest.mark.parametrize("bad, match", [
    ({"cell": 0.0}, "cell must be > 0"),
    ({"cell": float("nan")}, "cell must be a finite number"),
    ({"extent": -1.0}, "extent must be > 0"),
    ({"d_best": 3.0, "d_max": 3.0}, "d_best < d_max"),
    ({"d_best": -0.1}, "d_best must be >= 0"),
    ({"c_max": 0}, "c_max must be > 0"),
    ({"n_traj": 0}, "n_traj must be an integer >= 1"),
    ({"stride": 1.5}, "stride must be an integer >= 1"),
    ({"crop_size": True}, "crop_size must be an integer >= 1"),
    ({"n_bins": 0}, "n_bins must be an integer >= 1"),
    ({"center": "agent"}, r"center must be one of \('room', 'start'\)"),
    ({"height_band": (1.8, 0.1)}, "height_band must be a pair"),
    ({"height_band": 1.0}, "height_band must be a pair"),
    ({"categories": ("Cabinet", "Oven")}, "unknown quality map categories \\['Oven'\\]; allowed: Room, Cabinet"),
    ({"categories": "Cabinet"}, "categories must be a list"),
    ({"categories": ("Sink", "Sink")}, "must be unique"),
    ({"extent": 500.0, "cell": 0.01}, "<= 4096 cells"),
    ({"voxel": 0.1}, "unknown quality map option.*valid: cell, extent"),
])
def test_bad_config_raises_with_the_allowed_values(bad, match):
    with pytest.raises(ValueError, match=match):
        QualityMap(bad)


def test_config_from_mapping_and_channel_names():
    cfg = quality_map_config({"categories": ["Fridge", "Object"], "height_band": [0.2, 1.5], "n_bins": 4})
    assert cfg.categories == ("Fridge", "Object") and cfg.height_band == (0.2, 1.5)
    assert cfg.channel_names == ("exploration", "obstacle", "sem_Fridge", "sem_Object", "sem_others", "trajectory",
                                 "quality_0", "quality_1", "quality_2", "quality_3")
    assert QualityMap().channel_names[:3] == ("exploration", "obstacle", "sem_Room") and QualityMap().num_channels == C
    assert set(CFG.categories) < set(SEMANTIC_CATEGORIES)
    with pytest.raises(RuntimeError, match="TransformedEnv"):
        QualityMap()(TensorDict({}, []))


# ---------------------------------------------------------------------------------------------- real frames
def test_specs_and_rollout_batched(env2):
    check_env_specs(env2)
    spec = env2.observation_spec[QUALITY_MAP]
    assert spec.shape == (2, C, 64, 64) and spec.dtype == torch.float32
    td = env2.rollout(6)
    q, q0 = td["next", QUALITY_MAP], td[QUALITY_MAP]
    assert q.shape == (2, 6, C, 64, 64) and q.dtype == torch.float32 and q0.shape == (2, 6, C, 64, 64)
    assert 0.0 <= float(q.min()) and float(q.max()) <= 1.0
    assert (q[:, :, 0].flatten(2).sum(-1) > 0).all()  # every step sees something
    # the map only grows within an episode
    assert (q[:, -1, 0].sum((-1, -2)) > 0).all()
    assert env2.transform.full_map(1).shape == (C, 120, 120)


def test_serial_env_and_compose():
    env = SerialEnv(2, [functools.partial(_make_single, seed, crop_size=32) for seed in (3, 4)])
    try:
        check_env_specs(env)
        td = env.rollout(4)
        assert td["next", QUALITY_MAP].shape == (2, 4, C, 32, 32)
        assert td["next", keys.POSITION_COVERAGE].shape == (2, 4, 1)
    finally:
        env.close()


def test_obstacles_and_semantics_lie_on_the_ground_truth_furniture(env2):
    """Look down 15 degrees and turn around: the map's obstacle / semantic cells lie on fixture
    footprints (or the walls), and every fixture in the room shows up."""
    _drive(env2, [LOOK_DOWN] + [LEFT] * 12)
    names = env2.transform.channel_names
    tol = 0.1  # a point can be up to a half-diagonal (0.07 m) away from its cell's centre
    for e in range(2):
        kitchen, grid, m = env2.base_env.kitchens[e], env2.transform.grids[e], env2.transform.full_map(e)
        sx, sy = kitchen.spec.size
        fps = _fixture_footprints(kitchen)

        def wall_distance(x, y):
            return np.maximum(np.minimum.reduce([x, y, sx - x, sy - y]), 0.0)

        def furniture_distance(x, y, cats=None):
            d = np.full(np.shape(x), np.inf)
            for cat, fp in fps:
                if cats is None or cat in cats:
                    d = np.minimum(d, fp.distance(x, y))
            return d

        # exploration: inside the room, and most of it
        x, y = _cells(grid, m[0])
        assert x.min() > -tol and x.max() < sx + tol and y.min() > -tol and y.max() < sy + tol
        assert len(x) > 0.5 * (sx / grid.cell) * (sy / grid.cell)
        # obstacles: on furniture or walls
        x, y = _cells(grid, m[1] >= 0.25)
        d = np.minimum(wall_distance(x, y), furniture_distance(x, y))
        assert len(x) > 50 and (d <= tol).all(), f"obstacle cells off the furniture: {np.c_[x, y][d > tol]}"
        # semantic channels: each on its own category's footprints; the walls on the room boundary
        for cat in ("Cabinet", "Sink", "Stove", "DiningTable"):
            x, y = _cells(grid, m[names.index(f"sem_{cat}")])
            assert len(x) > 0, f"env {e}: no {cat} cell"
            assert (furniture_distance(x, y, {cat}) <= tol).all(), cat
        x, y = _cells(grid, m[names.index("sem_Room")])
        assert len(x) > 40 and (wall_distance(x, y) <= tol).all()
        # recall: most cells well inside the table top are obstacles once the top was seen
        (_, table), = [(c, f) for c, f in fps if c == "DiningTable"]
        ij = np.argwhere(np.ones(m[0].shape, dtype=bool))
        cx, cy = grid.cell_center(ij[:, 0], ij[:, 1])
        inner = _inside(table, cx, cy, margin=0.1)
        assert inner.sum() >= 20 and (m[1][tuple(ij[inner].T)] > 0).mean() > 0.9
        # doors and drawers count as their fixture; movable objects as "others"
        lut = semantic_lut(kitchen, CFG.categories)
        assert lut[kitchen.info("cabinet_1/door0").id] == CFG.categories.index("Cabinet")
        assert lut[kitchen.info("sink_3/door1").id] == CFG.categories.index("Sink")
        assert lut[kitchen.info("Apple_1").id] == len(CFG.categories) and lut[0] == -1


def _inside(fp: Footprint, x, y, margin):
    c, s = math.cos(fp.yaw), math.sin(fp.yaw)
    lx, ly = c * (x - fp.x) + s * (y - fp.y), -s * (x - fp.x) + c * (y - fp.y)
    return (np.abs(lx) <= fp.hx - margin) & (np.abs(ly) <= fp.hy - margin)


def test_quality_bins_after_rotating_in_place(env2):
    """Turn 6 x 30 degrees on the spot: only cells in the viewed directions have quality, each in the
    bin of its direction towards the camera, and nearer cells score higher."""
    outs = _drive(env2, [LEFT] * 6)
    T = torch.stack([o[keys.T_WORLD_CAM] for o in outs], 1).numpy().astype(np.float64)  # (2, 7, 4, 4)
    K = outs[0][keys.K][0].numpy()
    half_fov = math.atan(K[0, 2] / K[0, 0])
    w = 2 * np.pi / CFG.n_bins
    rings = 0
    for e in range(2):
        p = T[e, 0, :2, 3]
        assert np.allclose(T[e, :, :3, 3], T[e, 0, :3, 3])  # the camera did not move
        headings = np.array([heading_of(t) for t in T[e]])
        grid, m = env2.transform.grids[e], env2.transform.full_map(e)
        q = m[Q0:]
        ij = np.argwhere((q.max(0) > 0) | (m[0] > 0))
        cx, cy = grid.cell_center(ij[:, 0], ij[:, 1])
        r = np.hypot(cx - p[0], cy - p[1])
        far = r > 0.15
        az = np.arctan2(cy - p[1], cx - p[0])
        slack = np.arctan2(0.075, np.maximum(r, 1e-6)) + np.deg2rad(0.5)
        off = np.min(np.abs(_wrap(az[:, None] - headings[None, :])), axis=1)
        # 6 turns of 30 deg with a 90 deg view cover 270 deg: the sector behind has nothing
        assert (off[far] <= half_fov + slack[far]).all(), "a cell outside the views has quality or exploration"
        # each quality value sits in the bin of the cell's direction towards the camera
        for b, i, j in np.argwhere(q > 0):
            if np.hypot(*(np.array(grid.cell_center(i, j)) - p)) < 0.15:
                continue
            x0, y0 = grid.origin[0] + i * grid.cell, grid.origin[1] + j * grid.cell
            corners = np.array([[x0, y0], [x0 + grid.cell, y0], [x0, y0 + grid.cell], [x0 + grid.cell, y0 + grid.cell]])
            ang = np.arctan2(p[1] - corners[:, 1], p[0] - corners[:, 0])
            mid = np.arctan2(*(p - corners.mean(0))[::-1])
            rel = _wrap(ang - mid)
            gap = _wrap(b * w - mid)
            assert rel.min() - w / 2 - 1e-6 <= gap <= rel.max() + w / 2 + 1e-6, (b, i, j)
        # closer is better: never more than q(nearest distance in the cell), 0 beyond d_max, and
        # the near ring scores higher than the far ring
        qmax = q.max(0)[tuple(ij.T)]
        r_min = np.maximum(r - 0.0708, 0.0)
        assert (qmax <= quality_score(r_min, CFG.d_best, CFG.d_max) + 1e-6).all()
        assert (qmax[r_min > CFG.d_max] == 0).all()
        # band points are at most 1.4 m below the camera: a band cell nearer than 1 m scores >= 0.83,
        # one beyond 2.2 m <= 0.58
        band = m[1][tuple(ij.T)] > 0
        near, ring = band & (r < 1.0), band & (r > 2.2)
        assert near.sum() > 5
        assert qmax[near].min() >= quality_score(math.hypot(1.0 + 0.0708, 1.4), CFG.d_best, CFG.d_max) - 1e-6
        rings += int(ring.sum())
        if ring.any():
            assert qmax[ring].max() <= quality_score(2.2 - 0.0708, CFG.d_best, CFG.d_max) + 1e-6
            assert qmax[near].mean() > qmax[ring].mean()
    assert rings > 0


def test_trajectory_channel_follows_the_camera():
    env = _make_single(5, n_traj=5, crop=3.2, crop_size=64)  # 0.05 m pixels
    try:
        def policy(td):
            return torch.tensor(MOVE if bool(td[keys.ACTION_MASK][MOVE]) else LEFT)

        outs = _drive(env, [policy] * 12)
        xy = np.array([o[keys.T_WORLD_CAM][:2, 3].numpy() for o in outs], dtype=np.float64)
        grid = env.transform[1].grids[0]
        cells = [tuple(int(v) for v in grid.world_to_cell(x, y)) for x, y in xy]
        assert len(set(cells[-5:])) >= 3, "the agent hardly moved"
        want = np.zeros((grid.n, grid.n))
        for k, c in enumerate(cells[-5:]):  # oldest first: newer visits overwrite
            want[c] = 1.0 - (4 - k) / 5
        np.testing.assert_allclose(env.transform[1].full_map(0)[TRAJ], want, rtol=1e-6)
        # the camera's own cell is at the centre of the crop
        assert float(outs[-1][QUALITY_MAP][TRAJ, 28:36, 28:36].max()) == 1.0
    finally:
        env.close()


def test_partial_reset_clears_only_the_reset_env(env2):
    outs = _drive(env2, [LOOK_DOWN, LEFT, LEFT, LEFT, MOVE])
    before = [env2.transform.full_map(e) for e in range(2)]
    state = outs[-1].clone()  # TorchRL takes the envs that are not reset from the input: pass the state
    state["_reset"] = torch.tensor([[True], [False]])
    out = env2.reset(state)
    # env 1 kept its map (its frame is not fused a second time) and its crop
    np.testing.assert_array_equal(env2.transform.full_map(1), before[1])
    torch.testing.assert_close(out[QUALITY_MAP][1], outs[-1][QUALITY_MAP][1])
    # env 0 holds exactly its reset frame
    g0 = env2.transform.grids[0]
    assert g0.steps == 1
    ref = QualityGrid(CFG, g0.origin, semantic_lut(env2.base_env.kitchens[0], CFG.categories))
    ref.integrate(out[keys.DEPTH][0, 0].numpy(), out[keys.INSTANCE][0, 0].numpy(), out[keys.K][0].numpy(),
                  out[keys.T_WORLD_CAM][0].numpy(), int(out[keys.HELD_OBJECT][0]))
    np.testing.assert_array_equal(env2.transform.full_map(0), ref.full_map())
    assert env2.transform.full_map(0)[TRAJ].sum() == 1.0  # one position: the reset frame


def test_docs_example_runs():
    import re
    from pathlib import Path

    doc = (Path(__file__).parents[1] / "docs" / "quality_map.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    scope: dict = {}
    exec(compile(snippet, "docs/quality_map.md", "exec"), scope)
    try:
        assert scope["crop"].shape == (2, 5, C, 48, 48)
        assert scope["full"].shape == (C, 120, 120) and scope["grid"].origin == (-4.55, -4.55)
        assert scope["free"].dtype == bool and scope["names"] == CFG.channel_names
        check_env_specs(scope["env"])
    finally:
        scope["env"].close()
