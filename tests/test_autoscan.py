"""The ScanBot autoscan agent: viewpoint selection on hand-built grids, ROI path following, the local
next-best-view loop, exploration against ``random``, and ``imap-eval`` end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

from imap.cli.eval import main as eval_main
from imap.envs import KitchenEnv
from imap.eval import Job, resolve_policy, run_job
from imap.eval.policies import build_policy
from imap.scanbot import AutoscanConfig, AutoscanPolicy, Viewpoint, candidate_viewpoints, select_viewpoint
from imap.scanbot.autoscan import LOCAL, box_sum
from imap.transforms import CoverageMetrics

VIEW_ARGS = dict(n_yaw=12, look_deg=15.0, pitch_range=(-2, 4), eye_height=1.5, fovx_deg=90.0, d_best=1.5, d_max=3.0)


def _run(scene: str, steps: int, seed: int = 3, **kwargs):
    base = KitchenEnv({"scenes": scene, "max_steps": steps}, num_envs=1, seed=seed)
    env = TransformedEnv(base, CoverageMetrics())
    policy = AutoscanPolicy(env, seed=0, **kwargs)
    td = env.reset()
    policy.reset()
    actions = []
    for _ in range(steps):
        a = policy.act(td)
        actions.append(base.actions[int(a[0])])
        td.set("action", a)
        td = env.step(td).get("next")
    env.close()
    return policy, actions, td


@pytest.fixture(scope="module")
def eval_run():
    return _run("kitchen_eval_00", 200)


# --------------------------------------------------------------------------- pure helpers
def test_box_sum_matches_brute_force():
    a = np.random.default_rng(0).random((7, 9))
    s = box_sum(a, 2)
    p = np.pad(a, 2)
    np.testing.assert_allclose(s[3, 4], p[3:8, 4:9].sum())
    np.testing.assert_allclose(s[0, 0], a[:3, :3].sum())


def test_candidate_viewpoints_face_the_object_and_respect_the_mask():
    free = np.ones((11, 11), bool)
    free[5, 2] = False  # a blocked cell west of the object
    centre = np.array([5.5 * 0.25, 5.5 * 0.25, 0.9])  # over cell (5, 5)
    bins = np.zeros(8)
    cfg = AutoscanConfig()
    cands = candidate_viewpoints(free, {7: centre}, {7: bins}, cfg, **VIEW_ARGS)
    assert cands
    for v in cands:
        x, y = (v.cell[0] + 0.5) * 0.25, (v.cell[1] + 0.5) * 0.25
        d = math.hypot(centre[0] - x, centre[1] - y)
        assert cfg.view_min <= d <= cfg.view_max and free[v.cell]
        ang = math.atan2(centre[1] - y, centre[0] - x)  # the camera looks at the object
        off = (ang - v.yaw_steps * math.pi / 6 + math.pi) % (2 * math.pi) - math.pi
        assert abs(off) <= math.pi / 12 + 1e-9
        assert v.pitch_steps == round(math.degrees(math.atan2(1.5 - 0.9, d)) / 15)
        d3 = math.hypot(d, 1.5 - 0.9)  # nothing seen yet: the gain is the view's quality q(d)
        assert v.gain == pytest.approx(min(1.0, (3.0 - d3) / 1.5))
    cells = {v.cell for v in cands}
    assert (5, 2) not in cells and (5, 8) in cells  # blocked cells are infeasible
    # a used (cell, yaw) is masked: (5, 8) lies 0.75 m north of the object and faces it along -y (yaw step 9)
    assert ((5, 8), 9) in {(v.cell, v.yaw_steps) for v in cands}
    masked = candidate_viewpoints(free, {7: centre}, {7: bins}, cfg, used={((5, 8), 9)}, **VIEW_ARGS)
    assert ((5, 8), 9) not in {(v.cell, v.yaw_steps) for v in masked} and len(masked) == len(cands) - 1
    # bins already filled from +x (bin 0): views from the east gain nothing and are infeasible
    seen = bins.copy()
    seen[0] = 1.0
    east = [v for v in candidate_viewpoints(free, {7: centre}, {7: seen}, cfg, **VIEW_ARGS) if v.cell[1] == 5]
    assert east and all(v.cell[0] < 5 for v in east)


def test_select_viewpoint_takes_the_best_of_the_five_nearest():
    dist = np.full((10, 10), np.inf)
    for k in range(8):
        dist[k, 0] = float(k + 1)
    cands = [Viewpoint((k, 0), 0, 0, target=1, gain=g) for k, g in enumerate([0.3, 0.5, 0.4, 0.9, 0.6, 2.0, 3.0, 0.2])]
    cands.append(Viewpoint((9, 9), 0, 0, target=1, gain=5.0))  # unreachable
    v = select_viewpoint(cands, dist, heading=0, n_yaw=12, nearest=5)
    assert v.cell == (3, 0)  # the largest gain among the 5 nearest, not the global maximum (6, 0)
    assert select_viewpoint(cands, dist, 0, 12, nearest=1).cell == (0, 0)
    assert select_viewpoint([cands[-1]], dist, 0, 12) is None


def test_config_rejects_unknown_options():
    with pytest.raises(ValueError, match="unknown autoscan option"):
        AutoscanConfig.from_mapping({"kk": 3})


# --------------------------------------------------------------------------- behaviour in the env
def test_reaches_its_roi_goals_without_endless_rotation(eval_run):
    policy, actions, _ = eval_run
    st = policy.state[0]
    log = st.roi_log
    assert len(log) >= 3
    assert all(r["reached"] for r in log[:-1])  # the last one may be cut off by the budget
    run = longest = 0
    for a in actions:
        run = run + 1 if a.startswith("rotate") else 0
        longest = max(longest, run)
    # turns take the short way (at most half a circle per goal): never a full circle on the spot
    assert longest < policy.n_yaw
    assert "take" not in actions and "put" not in actions  # interact=False: it only scans
    assert {"global", "navigate", LOCAL} >= set(st.modes) and LOCAL in st.modes


def test_local_loop_views_objects_from_several_directions(eval_run):
    policy, _, _ = eval_run
    st = policy.state[0]
    targets = {v.target for v in st.views}
    assert len(st.views) >= 3 and targets
    assert all(st.free[v.cell] for v in st.views)
    assert len({(v.cell, v.yaw_steps) for v in st.views}) == len(st.views)  # each viewpoint once
    # a single view fills at most 2 adjacent 45-degree bins of a small object; the local loop more
    best = max(policy.filled_bins(st, o) for o in targets)
    assert best >= 3
    assert sum(policy.scanned(st, o) for o in targets) >= 2


def test_interact_option_takes_objects():
    policy, actions, _ = _run("tiny_kitchen", 80, interact=True)
    assert "take" in actions


def test_explores_more_than_random():
    out = {p: run_job(Job(resolve_policy(p), "kitchen_eval_00", 1, 120, seed=0)) for p in ("random", "autoscan")}
    pc = {p: o["position_coverage"][:, -1].mean() for p, o in out.items()}
    assert pc["autoscan"] > pc["random"] + 0.05, pc


def test_build_policy_and_eval_cli(tmp_path):
    spec = resolve_policy("autoscan")
    assert spec.kind == "autoscan"
    base = KitchenEnv({"scenes": "tiny_kitchen", "max_steps": 10}, num_envs=2, seed=0)
    env = TransformedEnv(base, CoverageMetrics())
    pol = build_policy(spec, env, seed=0)
    td = env.reset()
    pol.reset()
    a = pol.act(td)
    assert a.shape == (2,) and a.dtype == torch.int64
    env.close()
    out = tmp_path / "vox"
    eval_main(["voxels", "--policies", "autoscan", "random", "--scenes", "tiny_kitchen", "--episodes", "1",
               "--steps", "40", "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == {"autoscan", "random"}
    arrays = np.load(out / "arrays.npz")
    assert arrays["autoscan/observed_voxels"].shape[:2] == (1, 40)


# --------------------------------------------------------------------------- the learned global level
def test_global_env_specs_and_macro_steps():
    from torchrl.envs.utils import check_env_specs

    from imap.scanbot.global_env import GlobalScanEnv

    env = GlobalScanEnv("tiny_kitchen", num_envs=2, macro_steps=20, max_low_steps=40, seed=0)
    try:
        check_env_specs(env)
        td = env.reset()
        assert td["quality_map"].shape == (2, 21, 64, 64) and td["action_mask"].any(-1).all()
        td["action"] = td["action_mask"].float().argmax(-1)
        nxt = env.step(td)["next"]
        assert torch.isfinite(nxt["reward"]).all() and (env._low_steps > 0).all()
    finally:
        env.close()


_TINY_GLOBAL = ["env.scenes=tiny_kitchen", "env.num_envs=1", "env.macro_steps=20", "env.max_low_steps=40",
                "ppo.rollout=3", "ppo.epochs=1", "ppo.minibatch=2", "progress=false"]


def test_tiny_global_training_and_checkpoint_policy(tmp_path):
    """Two updates in one go and one update then a resume give the same rows and weights (the run
    directory of the main trainer: atomic checkpoints carrying their row, exact resume); the
    checkpoint drives the autoscan policy; a second start into the same directory is refused."""
    from imap.scanbot.train_global import CONFIG, main as train_main

    out, split = tmp_path / "sg", tmp_path / "split"
    train_main([str(CONFIG), f"out={out}", "ppo.updates=2", *_TINY_GLOBAL])
    import csv

    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 2
    assert all(math.isfinite(float(r[k])) for r in rows for k in ("loss_objective", "loss_critic", "loss_entropy"))
    train_main([str(CONFIG), f"out={split}", "ppo.updates=1", *_TINY_GLOBAL])
    with pytest.raises(SystemExit, match="already holds a ScanBot run.*resume=true"):
        train_main([str(CONFIG), f"out={split}", "ppo.updates=2", *_TINY_GLOBAL])
    train_main([str(CONFIG), f"out={split}", "ppo.updates=2", "resume=true", *_TINY_GLOBAL])
    assert list(csv.DictReader(open(split / "metrics.csv"))) == rows
    a, b = (torch.load(d / "checkpoints" / "latest.pt", weights_only=True) for d in (out, split))
    assert a["updates"] == b["updates"] == 2 and (split / "checkpoints" / "latest.prev.pt").exists()
    assert all(torch.equal(a["net"][k], b["net"][k]) for k in a["net"])
    policy, actions, _ = _run("tiny_kitchen", 40, global_checkpoint=str(out / "checkpoints" / "latest.pt"))
    assert policy.state[0].roi_log and policy.state[0].roi_log[0]["kind"] == "learned"