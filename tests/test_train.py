"""Training: configs, the policy, real PPO updates on a real KitchenEnv, resume after kill -9."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from imap.config import ConfigError, load_config
from imap.models.policy import HIDDEN, make_policy
from imap.rl.trainer import Trainer, RunPaths, train

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=1", "train.steps_per_env=32",
        "train.minibatch=32", "train.epochs=2", "env.max_steps=40", "train.eval_episodes=2"]


def test_configs_compose_with_defaults_and_overrides():
    nav = load_config(CONF / "nav.yaml")
    assert nav.env.interaction is False and nav.reward.alpha == 0.0 and nav.reward.beta == 0.2
    assert nav.train.lr == 1e-4 and nav.env.num_envs == 12  # from base.yaml
    both = load_config(CONF / "interact_nav.yaml", ["train.frames=200000", "env.num_envs=4"])
    assert both.train.frames == 200000 and both.env.num_envs == 4 and both.reward.alpha == 1.0
    inter = load_config(CONF / "interact.yaml")
    assert inter.reward.beta == 0.0 and inter.env.interaction is True


@pytest.mark.parametrize("override, match", [
    ("train.framez=3", "unknown config key 'train.framez'.*train.frames"),
    ("env.max_steps=abc", "env.max_steps must be an integer"),
    ("reward.alpha=yes", "reward.alpha must be a number"),
    ("nonsense", "key=value"),
])
def test_bad_config_fails_at_start(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(CONF / "interact_nav.yaml", [override])


def test_bad_config_from_the_cli_is_one_clear_line():
    out = subprocess.run([sys.executable, "-m", "imap.cli.train", str(CONF / "nav.yaml"), "env.num_envz=3"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode != 0
    assert "unknown config key 'env.num_envz'" in out.stderr and "Traceback" not in out.stderr


def test_policy_is_the_papers_network():
    m = make_policy(5, (80, 80), 7)
    assert m.trunk.module.n_flat == 1152
    n_params = sum(p.numel() for p in m.parameters())
    assert 1.1e6 < n_params < 1.3e6
    td = m.policy(__import__("tensordict").TensorDict({"observation": torch.rand(4, 5, 80, 80)}, [4]))
    assert td["action"].shape == (4,) and td["logits"].shape == (4, 7) and td["action_log_prob"].shape == (4,)


def test_pixel_trunk_matches_the_observation_transform():
    from tensordict import TensorDict

    from imap.transforms import AffordanceObservation

    m = make_policy(5, (80, 80), 7)
    pix = make_policy(5, (80, 80), 7, obs_key=None)
    pix.trunk.module.cnn.load_state_dict(m.trunk.module.state_dict())
    td = TensorDict({"rgb": torch.randint(0, 256, (3, 3, 80, 80), dtype=torch.uint8),
                     "affordance": torch.randint(0, 2, (3, 2, 80, 80), dtype=torch.uint8)}, [3])
    a = m.trunk(AffordanceObservation()(td.clone()))["hidden"]
    b = pix.trunk(td.clone())["hidden"]
    torch.testing.assert_close(a, b)


def test_critic_loss_trains_the_shared_trunk(tmp_path):
    cfg = load_config(CONF / "interact_nav.yaml", TINY)
    tr = Trainer(cfg, RunPaths(tmp_path))
    from tensordict import TensorDict
    n = 8
    td = TensorDict({"rgb": torch.randint(0, 256, (n, 3, 80, 80), dtype=torch.uint8),
                     "affordance": torch.randint(0, 2, (n, 2, 80, 80), dtype=torch.uint8),
                     "action": torch.randint(0, 7, (n,)),
                     "action_log_prob": torch.full((n,), -1.9), "advantage": torch.randn(n, 1),
                     "value_target": torch.randn(n, 1), "action_mask": torch.ones(n, 7, dtype=torch.bool)}, [n])
    out = tr.loss(td)
    assert HIDDEN not in td.keys()  # the loss computes the trunk itself, with gradients
    out["loss_critic"].backward()
    grad = tr.modules.trunk.module.cnn.conv[0].weight.grad
    assert grad is not None and grad.abs().sum() > 0


@pytest.mark.slow
def test_real_ppo_run_updates_parameters(tmp_path):
    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["train.frames=1024", "train.eval_every=512",
                                                         f"run_dir={tmp_path}"])
    before = None
    run = train(cfg, progress=False)
    ckpt = torch.load(run.latest, weights_only=False)
    assert ckpt["frames"] == 1024
    cfg2 = load_config(CONF / "interact_nav.yaml", TINY)
    fresh = Trainer(cfg2, RunPaths(tmp_path))  # same seed → same initial weights
    before = fresh.modules.state_dict()["trunk"]
    after = ckpt["modules"]["trunk"]
    assert any(not torch.equal(before[k], after[k]) for k in before)
    with open(run.metrics) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == list(range(64, 1025, 64))
    for r in rows:
        for k in ("loss_objective", "loss_critic", "loss_entropy", "kl_approx", "clip_fraction"):
            assert torch.isfinite(torch.tensor(float(r[k]))), (k, r[k])
    assert any(r["eval_return"] for r in rows) and run.best.exists()
    assert (run.root / "config.yaml").exists() and any((run.root / "tb").iterdir())
    # the interaction diagnostics agree with each other and with the reward weights (alpha 1, beta 0.2)
    for r in rows:
        chosen, feasible = float(r["take_chosen"]), float(r["take_feasible"])
        assert 0 <= chosen <= 1 and 0 <= feasible <= 1 and 1 <= int(r["threads"]) and float(r["cpu_others"]) >= 0
        if r["take_chosen_if_feasible"]:
            assert feasible > 0 and 0 <= float(r["take_chosen_if_feasible"]) <= 1
        assert 0 <= float(r["reward_nav"]) <= 0.2 and 0 <= float(r["reward_int"]) <= 1
    assert any(r["adv_take_if_feasible"] for r in rows), "no batch took where taking was feasible"
    assert sum(float(r["reward_nav"]) > 0 for r in rows) > len(rows) / 2


# kill -9 mid-run and an exact resume (every batch once in metrics.csv and TensorBoard):
# tests/test_run_safety.py::test_kill_9_second_process_and_ctrl_c_lose_and_duplicate_nothing


def test_resume_from_a_missing_run_fails_clearly(tmp_path):
    out = subprocess.run([sys.executable, "-m", "imap.cli.train", str(CONF / "nav.yaml"), f"resume={tmp_path}/nope"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode != 0 and "cannot resume: no checkpoint" in out.stderr


@pytest.mark.slow
def test_short_training_beats_the_random_policy_on_position_coverage(tmp_path):
    """2,048 frames of PPO on tiny_kitchen cover more positions than uniform random actions on the same
    episodes (measured 2026-12-23: random 0.135; trained 0.271 after 2,048 frames, 0.339 after 4,096).
    The trained figure is the run's own evaluation at its end (the last metrics row, the same fixed
    episodes as ``Trainer.evaluate``)."""
    from imap.factory import build_env

    over = ["env.scenes=tiny_kitchen", "env.num_envs=4", "env.num_workers=1", "train.steps_per_env=64",
            "env.max_steps=100", "train.frames=2048", "train.eval_every=100000", "train.eval_episodes=6",
            "train.eval_scenes=tiny_kitchen", "train.lr=3e-4", f"run_dir={tmp_path}"]
    cfg = load_config(CONF / "nav.yaml", over)
    run = train(cfg, progress=False)
    with open(run.metrics) as f:
        last = list(csv.DictReader(f))[-1]
    assert int(last["frames"]) == 2048
    trained = float(last["eval_position_coverage"])
    env = build_env(cfg, num_envs=6, seed=12345, env={"scenes": "tiny_kitchen"})
    torch.manual_seed(0)
    td = env.rollout(100, break_when_any_done=True)  # uniformly random actions, the same episodes
    random_pc = float(td[..., -1]["next", "position_coverage"].mean())
    env.close()
    assert trained > random_pc + 0.03, (trained, random_pc)


def test_fast_advantages_match_torchrl_gae(tmp_path):
    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["env.max_steps=20"])  # episode ends inside the batch
    tr = Trainer(cfg, RunPaths(tmp_path))
    col = tr.make_collector(64)
    batch = next(iter(col))
    col.shutdown()
    batch = batch.exclude(HIDDEN, ("next", HIDDEN)).reshape(-1, batch.shape[-1])
    assert batch["next", "done"].any()
    assert "state_value" in batch.keys()  # written during collection by collect_policy
    ref, ours, fresh = batch.exclude("state_value"), batch.clone(), batch.exclude("state_value")
    from torchrl.objectives.value import GAE

    gae = GAE(gamma=float(cfg.train.gamma), lmbda=float(cfg.train.lmbda), value_network=tr.modules.value,
              average_gae=False, deactivate_vmap=True)
    with torch.no_grad():
        gae(ref)
    tr.advantages(ours)
    tr.advantages(fresh)  # without collected values it computes them
    torch.testing.assert_close(fresh["advantage"], ref["advantage"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ours["advantage"], ref["advantage"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ours["value_target"], ref["value_target"], atol=1e-5, rtol=1e-5)


def test_rollout_mode_writes_images(tmp_path):
    out = subprocess.run([sys.executable, "-m", "imap.cli.train", str(CONF / "interact_nav.yaml"), "--rollout",
                          "env.scenes=tiny_kitchen", "rollout.steps=12", "rollout.image_every=4", f"run_dir={tmp_path}"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-1500:]
    png = tmp_path / "interact_nav__rollout" / "rollout.png"
    assert png.exists() and png.stat().st_size > 10_000


def test_original_arch_is_the_sb3_network_of_the_original_code():
    """model.arch=original: CustomCNN (no ReLU after conv3) + SB3 net_arch=[512, dict(vf=[512], pi=[512])]
    with Tanh, orthogonal init (action layer gain 0.01), zero biases; 1,443,976 parameters at 5x80x80, 7 actions."""
    from torch import nn

    m = make_policy(5, (80, 80), 7, {"arch": "original"}, obs_key=None)
    n_params = sum(p.numel() for p in m.parameters())
    assert n_params == (5 * 32 * 64 + 32) + (32 * 64 * 16 + 64) + (64 * 32 * 9 + 32) + (1152 * 512 + 512) \
        + (512 * 512 + 512) + (512 * 512 + 512 + 512 * 7 + 7) + (512 * 512 + 512 + 512 + 1) == 1_443_976
    net = m.trunk.module
    layers = [type(x).__name__ for x in net.trunk.cnn.conv] + [type(x).__name__ for x in net.trunk.cnn.fc] \
        + [type(x).__name__ for x in net.shared]
    assert layers == ["Conv2d", "ReLU", "Conv2d", "ReLU", "Conv2d", "Flatten", "Linear", "ReLU", "Linear", "Tanh"]
    assert [type(x).__name__ for x in m.actor_head.module] == ["Linear", "Tanh", "Linear"]
    assert [type(x).__name__ for x in m.value_head.module] == ["Linear", "Tanh", "Linear"]
    for lin in [x for x in m.parameters() if x.dim() == 1]:
        assert torch.count_nonzero(lin) == 0  # zero biases
    w = m.actor_head.module[2].weight  # orthogonal rows (7 x 512) with gain 0.01
    torch.testing.assert_close(w @ w.T, 1e-4 * torch.eye(7), atol=1e-6, rtol=0)
    imap = make_policy(5, (80, 80), 7, obs_key=None)
    assert isinstance(imap.trunk.module.cnn.conv[5], nn.ReLU)  # imap's own keeps its ReLU after conv3
    td = m.policy(__import__("tensordict").TensorDict(
        {"rgb": torch.randint(0, 256, (2, 3, 80, 80), dtype=torch.uint8),
         "affordance": torch.randint(0, 2, (2, 2, 80, 80), dtype=torch.uint8)}, [2]))
    assert td["logits"].shape == (2, 7) and td["hidden"].abs().max() <= 1.0  # the shared layer's Tanh


def test_the_update_threads_follow_the_load_only_when_asked(tmp_path, monkeypatch, capsys):
    """PyTorch's results depend on its thread count, so an update that took fewer threads while other
    processes were busy made a run (and its resume) depend on the machine's load — the cause of this
    file's flaky exact-equality tests on a busy machine. By default every update uses the same threads;
    ``train.adapt_threads=true`` lowers them to the free cores, and the one-line notice says which."""
    import csv

    import imap.rl.cpu as cpu

    cpus = cpu.available_cpus()
    if cpus < 2:
        pytest.skip("needs 2 CPUs to lower the threads")
    busy = cpu.CpuSample(ours=1.0, others=cpus - 1.0, cpus=cpus)  # one core left free
    monkeypatch.setattr(cpu.CpuMonitor, "sample", lambda self: busy)
    args = TINY + ["train.frames=64", "train.eval_every=0"]  # one batch each
    rows = {}
    for adapt in (False, True):
        run = train(load_config(CONF / "nav.yaml", args + [f"train.adapt_threads={str(adapt).lower()}",
                                                           f"run_dir={tmp_path / str(adapt)}"]), progress=True)
        with open(run.root / "metrics.csv") as f:
            rows[adapt] = {int(float(r["threads"])) for r in csv.DictReader(f)}
    said = capsys.readouterr()
    err = said.out + said.err  # tqdm.write: beside the bar
    assert rows[True] == {1} and rows[False] == {min(torch.get_num_threads(), cpus)}, rows
    assert "update threads lowered to 1" in err and "train.adapt_threads=true would lower" in err, err
    # a run saved before the option existed adapted: resumed, it goes on doing so
    from imap.rl.migrate import migrate

    assert migrate({"train": {"frames": 1}})["train"]["adapt_threads"] is True


def test_a_separate_learner_trains_exactly_as_one_that_is_the_collectors_policy(tmp_path, monkeypatch):
    """``device: cuda``'s path, on the CPU: the learner's modules and the policy the collector and the
    evaluation run are separate (a CPU copy, as with a GPU learner), the learner's weights pushed to
    the copy after every update. Two batches give the same weights, metrics and evaluation as the
    shared modules — without the push the second batch would be collected by the old weights."""
    from functools import partial

    import imap.rl.trainer as trainer_mod
    from imap.rl.modules import actor_copy

    args = TINY + ["train.frames=128", "train.eval_every=128"]
    shared = train(load_config(CONF / "nav.yaml", args + [f"run_dir={tmp_path / 'shared'}"]), progress=False)
    monkeypatch.setattr(trainer_mod, "actor_copy", partial(actor_copy, separate=True))
    pushes = []
    real_push = trainer_mod.Trainer.push_weights
    monkeypatch.setattr(trainer_mod.Trainer, "push_weights", lambda self: pushes.append(self.actor is not self.modules)
                        or real_push(self))
    split = train(load_config(CONF / "nav.yaml", args + [f"run_dir={tmp_path / 'split'}"]), progress=False)
    assert pushes and all(pushes)
    a, b = (torch.load(r.latest, weights_only=False) for r in (shared, split))
    for part in a["modules"]:
        assert all(torch.equal(a["modules"][part][k], b["modules"][part][k]) for k in a["modules"][part])
    assert a["row"]["eval_return"] == b["row"]["eval_return"] and a["row"]["loss_critic"] == b["row"]["loss_critic"]


def test_the_learner_device_is_checked_before_anything_runs():
    from imap.rl.checks import learner_device

    cfg = load_config(CONF / "nav.yaml", ["device=auto"])
    assert learner_device(cfg) == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="device=cuda: torch sees no CUDA device.*use device=cpu or device=auto"):
            learner_device(load_config(CONF / "nav.yaml", ["device=cuda"]))
    with pytest.raises(ConfigError, match="device must be one of cpu, cuda, auto or cuda:N"):
        load_config(CONF / "nav.yaml", ["device=tpu"])
