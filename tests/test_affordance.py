"""Affordances learned through interaction (issue 26): the U-Net and its model file, labels from the
attempts' outcomes, the figures, collection → training → evaluation on tiny_kitchen, and an env whose
affordance channels come from the network."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imap import keys
from imap.models.affordance import TRAIN_COMMAND, AffordanceUNet, load_affordance_model, save_affordance_model
from imap.rl.affordance import (ATTEMPT_NONE, average_precision, best_f1_threshold, collect, evaluate_model,
                                fires_at_centre, load_samples, targets, train_model)

TINY = {"scenes": "tiny_kitchen", "max_steps": 20}


def test_the_unet_and_its_model_file(tmp_path):
    torch.manual_seed(0)
    net = AffordanceUNet().eval()
    rgb = torch.randint(0, 255, (3, 3, 80, 80), dtype=torch.uint8)
    depth = torch.rand(3, 1, 80, 80) * 3
    p = net.probabilities(rgb, depth)
    assert p.shape == (3, 2, 80, 80) and ((p >= 0) & (p <= 1)).all()
    path = save_affordance_model(tmp_path / "m.pt", net, {"take": 0.4, "put": 0.6}, {"supervision": "gt"})
    back, thr, info = load_affordance_model(path)
    torch.testing.assert_close(back.probabilities(rgb, depth), p)
    assert thr == {"take": 0.4, "put": 0.6} and info == {"supervision": "gt"} and not list(tmp_path.glob(".*tmp"))
    # a missing, cut or foreign file: one line naming the command that trains one
    for bad, why in ((tmp_path / "none.pt", "no affordance model at"), (tmp_path / "cut.pt", "not a readable"),
                     (tmp_path / "other.pt", "not an imap affordance model")):
        if bad.name == "cut.pt":
            bad.write_bytes(path.read_bytes()[:1000])
        elif bad.name == "other.pt":
            torch.save({"format": "something else"}, bad)
        with pytest.raises(ValueError, match=why) as err:
            load_affordance_model(bad)
        assert TRAIN_COMMAND in str(err.value) and "\n" not in str(err.value)


def test_labels_from_interaction_mark_only_the_centre_cell():
    n, H, W = 3, 80, 80
    data = {"attempt": np.array([0, 1, ATTEMPT_NONE], np.int8), "success": np.array([True, False, False]),
            "gt": np.zeros((n, 2, H, W), bool)}
    y, w = targets(data, "interaction", H, W)
    box = (slice(32, 48), slice(32, 48))  # the centre cell of a 5 x 5 grid over 80 x 80
    assert w[0, 0][box].all() and w[0, 0].sum() == 256 and w[0, 1].sum() == 0 and (y[0, 0][box] == 1).all()
    assert w[1, 1].sum() == 256 and y[1].sum() == 0 and w[2].sum() == 0  # a failed put: 0; no attempt: unlabelled
    y, w = targets(data, "gt", H, W)
    assert w.all() and not y.any()
    with pytest.raises(ValueError, match="supervision must be interaction or gt"):
        targets(data, "sam", H, W)


def test_average_precision_threshold_and_the_centre_rule():
    assert average_precision(np.array([0.9, 0.8, 0.3, 0.1]), np.array([1, 0, 1, 0])) == pytest.approx((1 + 2 / 3) / 2)
    assert average_precision(np.array([0.9, 0.1]), np.array([1, 0])) == 1.0
    assert np.isnan(average_precision(np.array([0.5]), np.array([0])))
    assert best_f1_threshold(np.array([0.9, 0.8, 0.2, 0.1]), np.array([1, 1, 0, 0])) == 0.8
    ch = np.zeros((2, 80, 80), bool)
    ch[0, 32:48, 32:34] = True  # 32 of the cell's 256 pixels: 12.5 % > 5 %
    ch[1, 0:10, 0:10] = True  # outside the cell
    assert fires_at_centre(ch).tolist() == [True, False]


def test_the_interval_over_kitchens():
    from imap.stats import cluster_interval, t975

    r = cluster_interval([0.1, 0.3, float("nan"), 0.2])  # a kitchen without frames is left out
    assert r["clusters"] == 3 and r["mean"] == pytest.approx(0.2)
    assert r["ci95"] == pytest.approx([0.2 - t975(2) * 0.1 / np.sqrt(3), 0.2 + t975(2) * 0.1 / np.sqrt(3)])
    assert cluster_interval([0.5]) is None and t975(4) == 2.776


@pytest.mark.slow
def test_collect_train_evaluate_and_an_env_of_learned_channels(tmp_path):
    from torchrl.envs.utils import check_env_specs

    from imap.config import ConfigError, load_config
    from imap.factory import build_env
    from imap.rl.checks import preflight

    data = collect(tmp_path / "data", scenes="tiny_kitchen", samples=40, envs=2, shard=20, progress=False,
                   p_interact=0.5, max_steps=20)
    assert sorted(p.name for p in data.glob("*.npz")) == ["shard_00000.npz", "shard_00001.npz"]
    collect(data, scenes="tiny_kitchen", samples=60, envs=2, shard=20, progress=False, p_interact=0.5, max_steps=20)
    d = load_samples(data)  # resumed: a third shard, of new episodes
    assert len(d["attempt"]) == 60 and (d["attempt"] >= 0).sum() > 10 and d["rgb"].dtype == np.uint8
    model = train_model(data, tmp_path / "m.pt", supervision="gt", epochs=1, batch=16, progress=False)
    res = evaluate_model(model, data)
    for name in ("take", "put"):
        r = res["channels"][name]
        assert 0 <= r["iou"] <= 1 and r["threshold"] > 0 and "success_when_learned_fires" in r
        assert set(r["per_kitchen"]) <= {"tiny_kitchen"}  # rates by kitchen, named
        assert r["success_learned_minus_gt_by_kitchen"] is None  # one kitchen: no interval over kitchens

    cfg = {"env": {**TINY, "affordance": "learned", "affordance_model": str(model)}}
    env = build_env(cfg, num_envs=2, seed=0)
    try:
        check_env_specs(env)
        td = env.rollout(3)
        net, thr, _ = load_affordance_model(model)
        want = net.probabilities(td[keys.RGB], td[keys.DEPTH]) >= torch.tensor([thr["take"], thr["put"]]).reshape(1, 2, 1, 1)
        assert torch.equal(td[keys.AFFORDANCE].reshape(-1, 2, 80, 80).bool(), want)  # the network's, not the simulator's
    finally:
        env.close()
    # a missing model: one line before any kitchen, from build_env and from the trainer's checks
    with pytest.raises(ValueError, match="no affordance model at .*python -m imap.rl.affordance collect"):
        build_env({"env": {**TINY, "affordance": "learned", "affordance_model": str(tmp_path / "no.pt")}},
                  num_envs=1, seed=0)
    cfg = load_config("conf/interact_nav.yaml", ["env.affordance=learned", f"env.affordance_model={tmp_path}/no.pt"])
    with pytest.raises(ConfigError, match="env.affordance: learned: no affordance model"):
        preflight(cfg)
    with pytest.raises(ValueError, match="affordance must be one of gt, learned"):
        build_env({"env": {**TINY, "affordance": "sam"}}, num_envs=1, seed=0)


def test_the_shipped_model_loads_and_is_not_a_policy():
    from imap.models.affordance import SHIPPED_MODEL
    from imap.rl.checkpoint_files import NOT_POLICIES, shipped_checkpoints

    assert SHIPPED_MODEL.stem in NOT_POLICIES and SHIPPED_MODEL.stem not in shipped_checkpoints()
    net, thr, info = load_affordance_model(SHIPPED_MODEL)
    assert info["supervision"] == "interaction" and set(thr) == {"take", "put"}
    p = net.probabilities(torch.zeros(2, 3, 80, 80, dtype=torch.uint8), torch.ones(2, 1, 80, 80))
    assert p.shape == (2, 2, 80, 80) and bool(((p >= 0) & (p <= 1)).all())


def test_onnx_runtime_gives_the_networks_channels_on_real_frames_and_its_absence_is_one_line(monkeypatch):
    """``env.affordance_runtime: onnxruntime`` (the env's learned channels ~4x faster): on a real
    kitchen's frames its probabilities are PyTorch's to 1e-4 and its channels the same pixels; the
    env passes TorchRL's spec check and survives a copy (the session is exported again); without
    ONNX Runtime the config is one line naming the extra."""
    import copy
    import importlib.util

    from torchrl.envs.utils import check_env_specs

    from imap.factory import build_env
    from imap.models.unet import OnnxRuntimeUNet, inference_net, require_runtime

    pytest.importorskip("onnxruntime")
    env = build_env({"env": {**TINY, "interaction": True, "affordance": "learned", "affordance_runtime": "onnxruntime"}},
                    num_envs=2, seed=0)
    check_env_specs(env)
    lat = env.transform[1]
    assert isinstance(lat.net, OnnxRuntimeUNet)
    td = env.rollout(6, break_when_any_done=False)
    rgb, depth = td["next", keys.RGB].flatten(0, 1), td["next", keys.DEPTH].flatten(0, 1)
    net, thresholds, _ = load_affordance_model(None)
    with torch.inference_mode():
        want = net.probabilities(rgb, depth)
    got = lat.net.probabilities(rgb, depth)
    assert got.shape == want.shape == (12, 2, 80, 80) and float((got - want).abs().max()) < 1e-4
    t = torch.tensor([thresholds[c] for c in net.channels]).reshape(1, -1, 1, 1)
    assert float(((got >= t) != (want >= t)).float().mean()) < 1e-3
    assert float(copy.deepcopy(lat.net).probabilities(rgb[:1], depth[:1]).sub(want[:1]).abs().max()) < 1e-4
    env.close()
    assert inference_net(net, "torch") is net
    from imap.models.unet import RUNTIMES
    from imap.sim.world import AFFORDANCE_RUNTIMES

    assert AFFORDANCE_RUNTIMES == RUNTIMES  # the sim's copy of the names (the sim does not import the models)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnxruntime" else real(name, *a))
    with pytest.raises(ValueError, match=r"^runtime onnxruntime needs onnxruntime \(the onnx extra: pip install"):
        require_runtime("onnxruntime")
    with pytest.raises(ValueError, match="must be one of torch, onnxruntime, got 'tvm'"):
        require_runtime("tvm")
