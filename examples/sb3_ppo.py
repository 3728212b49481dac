"""Stable-Baselines3's PPO on imap's gymnasium env, with the paper's hyperparameters.

    pip install -e ".[sb3]"          # or: IMAP_EXTRAS=sb3 bash scripts/bootstrap.sh
    python examples/sb3_ppo.py --scenes train --timesteps 1000000 --envs 12 --out runs/sb3

The original code (cmakcay/interaction-mapping ``trainer.py``) trains SB3's ``PPO("CnnPolicy", ...)``
with ``n_steps=256, batch_size=128, n_epochs=4, learning_rate=1e-4, ent_coef=0.01`` on 12 envs, the
features extractor ``models/CustomCNN.py`` (512 features) and ``net_arch=[512, dict(vf=[512],
pi=[512])]``: a shared 512-unit Tanh layer, then 512-unit Tanh heads. SB3 2.x no longer has shared
layers in ``net_arch``, so the shared layer sits at the end of the features extractor here (shared
by actor and critic, as PPO shares the extractor): the same network. The env is
``imap/Kitchen-v0`` with ``observation="image"`` (the 5-channel uint8 image the original feeds SB3)
and the paper's reward (``alpha=1, beta=0.2``); OC and PC come through ``Monitor``'s
``info_keywords`` into SB3's episode info.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium
import numpy as np
import torch
from torch import nn

import imap.envs.gym  # noqa: F401  (registers imap/Kitchen-v0)

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
except ImportError:  # one line, with the fix
    raise SystemExit("examples/sb3_ppo.py needs Stable-Baselines3: pip install -e '.[sb3]'") from None

PAPER = dict(n_steps=256, batch_size=128, n_epochs=4, learning_rate=1e-4, ent_coef=0.01)  # trainer.py
INFO = ("object_coverage", "position_coverage")


class CustomCNN(BaseFeaturesExtractor):
    """The original's ``models/CustomCNN.py`` (no ReLU after the third conv; Linear 1152 → 512 +
    ReLU), followed by its policy's shared ``Linear 512 → 512 + Tanh`` layer."""

    def __init__(self, observation_space: gymnasium.spaces.Box, features_dim: int = 512):
        super().__init__(observation_space, features_dim)
        c = observation_space.shape[0]
        self.cnn = nn.Sequential(nn.Conv2d(c, 32, 8, stride=4), nn.ReLU(True), nn.Conv2d(32, 64, 4, stride=2),
                                 nn.ReLU(True), nn.Conv2d(64, 32, 3, stride=1), nn.Flatten())
        with torch.no_grad():
            n = self.cnn(torch.zeros(1, *observation_space.shape)).shape[1]  # 1152 at 80 x 80
        self.linear = nn.Sequential(nn.Linear(n, features_dim), nn.ReLU(True))
        self.shared = nn.Sequential(nn.Linear(features_dim, features_dim), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.shared(self.linear(self.cnn(obs)))


def make_env(scenes, seed: int, max_steps: int | None = None):
    def _init():
        env = gymnasium.make("imap/Kitchen-v0", config={"scenes": scenes, **({"max_steps": max_steps} if max_steps else {})},
                             observation="image")
        env.reset(seed=seed)
        return Monitor(env, info_keywords=INFO)
    return _init


def make_model(venv, seed: int = 0, **overrides) -> PPO:
    """SB3's PPO with the paper's hyperparameters and network (``overrides`` replace them)."""
    policy_kwargs = dict(features_extractor_class=CustomCNN, features_extractor_kwargs=dict(features_dim=512),
                         net_arch=dict(pi=[512], vf=[512]), activation_fn=nn.Tanh)
    return PPO("CnnPolicy", venv, seed=seed, verbose=0, policy_kwargs=policy_kwargs, **{**PAPER, **overrides})


def episode_returns(model, scenes, episodes: int, seed: int, max_steps: int | None = None,
                    random: bool = False) -> np.ndarray:
    """Returns of ``episodes`` fixed episodes (seeds ``seed``, ``seed + 1``, ...), actions sampled from
    ``model`` (or uniformly with ``random``, from a generator seeded by ``seed``)."""
    env = make_env(scenes, seed, max_steps)()
    rng = np.random.default_rng(seed)
    out = []
    try:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            total, done = 0.0, False
            while not done:
                a = int(rng.integers(env.action_space.n)) if random else int(model.predict(obs, deterministic=False)[0])
                obs, r, term, trunc, _ = env.step(a)
                total, done = total + r, term or trunc
            out.append(total)
    finally:
        env.close()
    return np.array(out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default="train")
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--envs", type=int, default=12, help="env processes (the original: 12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/sb3"))
    p.add_argument("--in-process", action="store_true", help="DummyVecEnv instead of one process per env")
    a = p.parse_args(argv)
    if a.timesteps < 1 or a.envs < 1:
        p.error("--timesteps and --envs must be positive")
    fns = [make_env(a.scenes, a.seed * 1000 + i) for i in range(a.envs)]
    venv = DummyVecEnv(fns) if a.in_process or a.envs == 1 else SubprocVecEnv(fns)
    model = make_model(venv, a.seed, tensorboard_log=str(a.out / "tb"))
    model.learn(total_timesteps=a.timesteps, progress_bar=False)
    a.out.mkdir(parents=True, exist_ok=True)
    model.save(a.out / "ppo_imap")
    venv.close()
    print(f"saved {a.out / 'ppo_imap.zip'}")


if __name__ == "__main__":
    main()
