"""Stable-Baselines3 on imap's gymnasium env (issue 24): the paper's PPO (examples/sb3_ppo.py) learns
on tiny_kitchen, the env's observation modes pass gymnasium's checker, reward weights are keywords
and OC/PC reach SB3's episode info."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import imap.envs.gym  # noqa: F401
from imap import keys

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
TINY = {"scenes": "tiny_kitchen", "max_steps": 64}


@pytest.mark.parametrize("mode", ["full", "policy", "image"])
def test_observation_modes_pass_the_checker_and_keep_ground_truth_in_info(mode):
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("imap/Kitchen-v0", config=TINY, observation=mode)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        assert not caught, [str(w.message) for w in caught]
        obs, info = env.reset(seed=0)
        assert set(info) >= {"object_coverage", "position_coverage", keys.ACTION_MASK}
        if mode == "full":
            assert keys.T_WORLD_CAM in obs and "ground_truth" not in info
            return
        image = obs if mode == "image" else obs["image"]
        assert image.shape == (5, 80, 80) and image.dtype == np.uint8 and set(np.unique(image[3:])) <= {0, 255}
        assert set(info["ground_truth"]) >= {keys.DEPTH, keys.INSTANCE, keys.K, keys.T_WORLD_CAM}
        if mode == "policy":
            assert set(obs) == {"image", keys.ACTION_MASK}
            assert np.array_equal(obs[keys.ACTION_MASK].astype(bool), env.unwrapped.action_masks())
    finally:
        env.close()


def test_reward_is_the_weighted_training_reward_with_the_terms_in_info():
    """alpha/beta are keywords (the paper's 1 and 0.2 by default); reward = reward_int + reward_nav."""
    for kw, (a, b) in (({}, (1.0, 0.2)), (dict(alpha=2.0, beta=0.5), (2.0, 0.5))):
        env = gymnasium.make("imap/Kitchen-v0", config=TINY, **kw)
        try:
            env.reset(seed=0)
            total_nav = 0.0
            for t in range(30):
                _, r, _, _, info = env.step(t % 3)  # move, turn: new cells
                assert r == pytest.approx(info["reward_int"] + info["reward_nav"])
                assert info["reward_nav"] in (0.0, pytest.approx(b)) and info["reward_int"] in (0.0, pytest.approx(a))
                total_nav += info["reward_nav"]
            assert total_nav > 0
        finally:
            env.close()
    with pytest.raises(ValueError, match="observation must be one of full, policy, image"):
        gymnasium.make("imap/Kitchen-v0", config=TINY, observation="rgb")


@pytest.mark.slow
def test_sb3_ppo_with_the_papers_settings_learns_on_tiny_kitchen():
    """SB3's PPO (the paper's hyperparameters and network, 1,443,976 parameters as imap's
    model.arch=original) for 4,096 steps on 2 envs: the mean return of 16 fixed episodes is above a
    uniform random policy's on the same episodes (measured 2026-12-22: random 1.28 over 8 episodes,
    PPO 1.90 after 4,096 steps, 2.88 after 8,192); OC and PC reach SB3's episode info."""
    import sb3_ppo as ex
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([ex.make_env("tiny_kitchen", i, 64) for i in range(2)])
    model = ex.make_model(venv, seed=0)
    assert sum(p.numel() for p in model.policy.parameters()) == 1_443_976
    model.learn(total_timesteps=4096)
    infos = list(model.ep_info_buffer)
    assert infos and all(0 <= e["position_coverage"] <= 1 and "object_coverage" in e for e in infos)
    venv.close()
    random = ex.episode_returns(None, "tiny_kitchen", 16, 100, 64, random=True)
    trained = ex.episode_returns(model, "tiny_kitchen", 16, 100, 64)
    assert trained.mean() > random.mean(), (trained.mean(), random.mean())


def test_make_vec_is_one_batched_env_that_resets_in_the_same_step():
    """``gymnasium.make_vec`` gives N kitchens in one batched KitchenEnv (not N envs); kitchen 0 of
    it acts as the single env with the same seed; an ended episode is reset in the same step, its
    last observation and OC/PC in ``final_obs`` / ``final_info``."""
    from imap.gym import KitchenVectorEnv

    cfg = {"scenes": "tiny_kitchen", "max_steps": 6}
    vec = gymnasium.make_vec("imap/Kitchen-v0", num_envs=2, config=cfg, observation="policy", beta=0.5)
    one = gymnasium.make("imap/Kitchen-v0", config=cfg, observation="policy", beta=0.5)
    try:
        assert isinstance(vec, KitchenVectorEnv) and len(vec.base.worlds) == 2
        assert vec.observation_space["image"].shape == (2, 5, 80, 80)
        obs, info = vec.reset(seed=0)
        o1, _ = one.reset(seed=0)
        assert np.array_equal(obs["image"][0], o1["image"])
        for t in range(6):
            obs, r, term, trunc, info = vec.step(np.array([t % 3, 1]))
            o1, r1, _, tr1, i1 = one.step(t % 3)
            assert r[0] == pytest.approx(r1) and trunc[0] == tr1
            if t < 5:
                assert np.array_equal(obs["image"][0], o1["image"]) and "final_obs" not in info
        assert trunc.all() and info["_final_obs"].all()
        assert np.array_equal(info["final_obs"]["image"][0], o1["image"])  # the last frame, not the reset's
        assert info["final_info"]["position_coverage"][0] == pytest.approx(i1["position_coverage"])
        assert (info["position_coverage"] <= info["final_info"]["position_coverage"]).all()  # a fresh episode
        vec.step(np.array([0, 0]))  # goes on without a reset call
        with pytest.raises(ValueError, match="actions must be 2 integers in 0..6"):
            vec.step(np.array([0, 9]))
    finally:
        vec.close(), one.close()
