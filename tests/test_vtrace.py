"""V-trace for masked PPO: a hand-computed example, GAE at ρ = c = 1, the trainer's ratio, a real run."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Categorical

from imap.config import ConfigError, load_config
from imap.rl.trainer import RunPaths, Trainer, train
from imap.rl.vtrace import feasible_mass, log_importance_ratio, vtrace_targets

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
TINY = ["env.scenes=tiny_kitchen", "env.num_envs=2", "env.num_workers=1", "train.steps_per_env=32",
        "train.minibatch=32", "train.epochs=2", "env.max_steps=40", "train.eval_episodes=2",
        "train.eval_scenes=tiny_kitchen"]
VTRACE = ["model.masked_actions=true", "loss.mask_correction=vtrace"]


def _col(*x: float) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float64).reshape(len(x), 1)


def test_hand_computed_example_with_an_episode_end_and_truncated_weights():
    # 4 steps, the episode ends after step 1; γ = 0.9, λ = 0.5 (γλ = 0.45), ρ̄ = 1, c̄ = 0.6
    V = _col(1.0, 2.0, 0.5, 1.0)
    V_next = _col(2.0, 3.0, 1.0, 2.0)  # V_next[1] = 3: the last observation of the first episode
    r = _col(1.0, 0.0, 2.0, 1.0)
    done = _col(0, 1, 0, 0).bool()
    ratio = _col(0.5, 2.0, 1.0, 0.8)  # π / π_mask
    # ρ = min(1, ratio) = [0.5, 1, 1, 0.8] (ρ̄ clips t=1); c = min(0.6, ratio) = [0.5, 0.6, 0.6, 0.6]
    # env 0: the episode terminated (no bootstrap); env 1: it was truncated (bootstrap from V_next[1])
    # δ env 0 = r + 0.9 V_next (1 - term) - V = [1.8, -2.0, 2.4, 1.8]; env 1: δ_1 = 0 + 2.7 - 2 = 0.7
    # ρδ env 0 = [0.9, -2.0, 2.4, 1.44]; env 1: ρδ_1 = 0.7
    # A_3 = 1.44
    # A_2 = 2.4 + 0.45 * 0.6 * 1.44 = 2.7888
    # A_1 = ρδ_1 + 0.45 * 0.6 * (1 - done_1) * A_2 = ρδ_1        (-2.0, or 0.7 truncated)
    # A_0 = 0.9 + 0.45 * 0.5 * A_1                                (0.45, or 1.0575)
    two = lambda x: torch.stack([x, x])  # noqa: E731
    term = torch.stack([done, torch.zeros_like(done)])
    vs, adv = vtrace_targets(two(V), two(V_next), two(r), two(done), two(ratio.log()), gamma=0.9, lmbda=0.5,
                             rho_bar=1.0, c_bar=0.6, terminated=term)
    torch.testing.assert_close(adv, torch.stack([_col(0.45, -2.0, 2.7888, 1.44), _col(1.0575, 0.7, 2.7888, 1.44)]))
    torch.testing.assert_close(vs, torch.stack([_col(1.45, 0.0, 3.2888, 2.44), _col(2.0575, 2.7, 3.2888, 2.44)]))
    # without ``terminated``, ``done`` also stops the bootstrap: the δ_t with (1 - done_t)
    vs0, adv0 = vtrace_targets(V, V_next, r, done, ratio.log(), 0.9, 0.5, rho_bar=1.0, c_bar=0.6)
    torch.testing.assert_close(adv0, _col(0.45, -2.0, 2.7888, 1.44))
    # larger bars clip nothing: ρ = c = ratio, so the trace weighs 0.5 and 1.0 at t = 0 and 2
    # A_3 = 0.8 * 1.8 = 1.44; A_2 = 2.4 + 0.45 * 1.0 * 1.44 = 3.048; A_1 = 2 * -2 = -4;
    # A_0 = 0.9 + 0.45 * 0.5 * -4 = 0.0
    _, adv2 = vtrace_targets(V, V_next, r, done, ratio.log(), 0.9, 0.5, rho_bar=10.0, c_bar=10.0)
    torch.testing.assert_close(adv2, _col(0.0, -4.0, 3.048, 1.44))


def test_without_correction_vtrace_is_gae():
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    g = torch.Generator().manual_seed(0)
    B, T = 3, 17
    v, v_next, r = (torch.randn(B, T, 1, generator=g) for _ in range(3))
    done = torch.rand(B, T, 1, generator=g) < 0.15
    term = done & (torch.rand(B, T, 1, generator=g) < 0.5)
    adv_ref, target_ref = generalized_advantage_estimate(0.99, 0.95, v, v_next, r, done, term, time_dim=-2)
    vs, adv = vtrace_targets(v, v_next, r, done, torch.zeros(B, T, 1), 0.99, 0.95, terminated=term)
    torch.testing.assert_close(adv, adv_ref)
    torch.testing.assert_close(vs, target_ref)


def test_bad_shapes_and_bars_fail():
    x = torch.zeros(2, 4, 1)
    with pytest.raises(ValueError, match=r"\(\*B, T, 1\)"):
        vtrace_targets(x, x, x, x.bool(), torch.zeros(2, 4), 0.9, 0.9)
    with pytest.raises(ValueError, match="positive"):
        vtrace_targets(x, x, x, x.bool(), x, 0.9, 0.9, rho_bar=0.0)


def test_masked_importance_ratio_is_the_feasible_mass():
    from torchrl.modules import MaskedCategorical

    g = torch.Generator().manual_seed(1)
    logits = torch.randn(64, 7, generator=g)
    mask = torch.rand(64, 7, generator=g) < 0.6
    mask[:, 0] = True
    dist = MaskedCategorical(logits=logits, mask=mask)
    a = dist.sample()
    log_rho = log_importance_ratio(logits, a, dist.log_prob(a))
    z = feasible_mass(logits, mask)
    torch.testing.assert_close(log_rho.exp(), z)  # π(a)/π_mask(a) = Z(s) for every feasible a
    assert (z <= 1 + 1e-6).all() and (z[mask.all(-1)] > 1 - 1e-6).all()


def _synthetic_batch(trainer: Trainer, mask: torch.Tensor, B: int = 2, T: int = 6) -> TensorDict:
    """A (B, T) rollout with random pixels whose actions, log-probs, logits and values come from
    the trainer's own collection policy (masked by ``mask``, (B, T, n_actions)); done after step 2."""
    g = torch.Generator().manual_seed(2)

    def obs():
        return {"rgb": torch.randint(0, 256, (B, T, 3, 80, 80), dtype=torch.uint8, generator=g),
                "affordance": torch.randint(0, 2, (B, T, 2, 80, 80), dtype=torch.uint8, generator=g),
                "action_mask": mask}

    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[:, 2] = True
    td = TensorDict({**obs(), "next": TensorDict({**obs(), "reward": torch.randn(B, T, 1, generator=g),
                                                  "done": done, "terminated": torch.zeros_like(done)}, [B, T])},
                    [B, T])
    with torch.no_grad(), torch.random.fork_rng():
        torch.manual_seed(3)
        out = trainer.modules.collect_policy(td.reshape(-1)).reshape(B, T)
    return out.exclude("hidden")


def test_trainer_vtrace_without_masked_out_actions_matches_its_gae(tmp_path):
    vt = Trainer(load_config(CONF / "interact_nav.yaml", TINY + VTRACE), RunPaths(tmp_path))
    gae = Trainer(load_config(CONF / "interact_nav.yaml", TINY + ["model.masked_actions=true"]), RunPaths(tmp_path))
    batch = _synthetic_batch(vt, torch.ones(2, 6, 7, dtype=torch.bool))  # π_mask = π: ρ = c = 1
    a, b = batch.clone(), batch.clone()
    vt.advantages(a)
    gae.advantages(b)  # same seed, same weights
    torch.testing.assert_close(a["advantage"], b["advantage"])
    torch.testing.assert_close(a["value_target"], b["value_target"])


def test_trainer_vtrace_ratio_is_over_the_masked_behaviour(tmp_path):
    vt = Trainer(load_config(CONF / "interact_nav.yaml", TINY + VTRACE), RunPaths(tmp_path))
    plain = Trainer(load_config(CONF / "interact_nav.yaml", TINY + ["model.masked_actions=true"]), RunPaths(tmp_path))
    mask = torch.ones(2, 6, 7, dtype=torch.bool)
    mask[..., 5:] = False  # take and put infeasible everywhere
    batch = _synthetic_batch(vt, mask)
    log_z = feasible_mass(batch["logits"], mask).log()
    a, b = batch.clone(), batch.clone()
    vt.advantages(a)
    plain.advantages(b)
    assert not torch.allclose(a["advantage"], b["advantage"])  # the correction does something
    with torch.no_grad():
        # before any update π_θ = π_old: the masked loss's ratio is 1, the corrected one π/π_mask = Z
        out_vt, out_plain = vt.loss(a.reshape(-1)), plain.loss(b.reshape(-1))
    assert abs(float(out_plain["kl_approx"])) < 1e-6
    torch.testing.assert_close(out_vt["kl_approx"], -log_z.mean(), atol=1e-5, rtol=1e-5)
    # the entropy bonus is that of the trained policy: π over all 7 actions
    torch.testing.assert_close(out_vt["entropy"], Categorical(logits=batch["logits"]).entropy().mean())


def test_vtrace_without_masking_is_a_config_error(tmp_path):
    cfg = load_config(CONF / "interact_nav.yaml", TINY + ["loss.mask_correction=vtrace", f"run_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="needs model.masked_actions=true"):
        Trainer(cfg, RunPaths(tmp_path))
    with pytest.raises(ConfigError, match="needs model.masked_actions=true"):
        train(cfg, progress=False)
    assert not any(tmp_path.iterdir())  # failed before making a run directory
    with pytest.raises(ConfigError, match="must be one of none, vtrace"):
        Trainer(load_config(CONF / "interact_nav.yaml", ["loss.mask_correction=retrace"]), RunPaths(tmp_path))
    out = subprocess.run([sys.executable, "-m", "imap.cli.train", str(CONF / "interact_nav.yaml"),
                          "loss.mask_correction=vtrace", f"run_dir={tmp_path}"], capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode != 0 and "needs model.masked_actions=true" in out.stderr
    assert "Traceback" not in out.stderr


def test_masked_configs():
    masked = load_config(CONF / "interact_nav_masked.yaml")
    vt = load_config(CONF / "interact_nav_masked_vtrace.yaml")
    base = load_config(CONF / "interact_nav.yaml")
    assert base.loss.mask_correction == "none" and base.model.masked_actions is False
    assert masked.model.masked_actions is True and masked.loss.mask_correction == "none"
    assert vt.model.masked_actions is True and vt.loss.mask_correction == "vtrace"
    assert masked.reward == vt.reward == base.reward and masked.train == vt.train == base.train


@pytest.mark.slow
def test_real_vtrace_run_updates_parameters(tmp_path):
    over = TINY + VTRACE + ["train.frames=128", "train.eval_every=100000", f"run_dir={tmp_path}"]
    run = train(load_config(CONF / "interact_nav.yaml", over), progress=False)
    ckpt = torch.load(run.latest, weights_only=False)
    assert ckpt["frames"] == 128 and ckpt["config"]["loss"]["mask_correction"] == "vtrace"
    fresh = Trainer(load_config(CONF / "interact_nav.yaml", TINY + VTRACE), RunPaths(tmp_path)).modules.state_dict()
    for part in ("trunk", "actor_head", "value_head"):
        assert any(not torch.equal(fresh[part][k], ckpt["modules"][part][k]) for k in fresh[part]), part
    with open(run.metrics) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [64, 128]
    for r in rows:
        for k in ("loss_objective", "loss_critic", "loss_entropy", "kl_approx", "clip_fraction", "explained_variance"):
            assert math.isfinite(float(r[k])), (k, r[k])
        assert 0.0 < float(r["feasible_mass"]) <= 1.0
    assert math.isfinite(float(rows[-1]["eval_return"]))
