"""PPO for ScanBot's global ROI policy on :class:`~imap.scanbot.global_env.GlobalScanEnv`.

``python -m imap.scanbot.train_global conf/scanbot_global.yaml [key=value ...]`` writes
``<out>/checkpoints/latest.pt`` (load it with ``AutoscanPolicy(global_checkpoint=...)``) and
``<out>/metrics.csv`` (a row per update, flushed as it is written). TorchRL ``ClipPPOLoss`` + ``GAE``;
actor and critic are separate :class:`~imap.scanbot.learned_roi.GlobalNet` CNNs on the quality-map
crop; the actor samples from a ``MaskedCategorical`` over the feasible ROI blocks. Each update collects
``ppo.rollout`` macro steps per env from a fresh reset, then runs the PPO update of the main trainer
(:func:`imap.rl.ppo.ppo_update`: shuffled full minibatches from a generator seeded by ``seed`` and
the update, gradient norm clipped to :data:`MAX_GRAD_NORM`).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from imap import keys
from imap.config import load_config, to_container
from imap.rl.ppo import ppo_update
from imap.scanbot.global_env import GlobalScanEnv
from imap.scanbot.learned_roi import GlobalNet

CONFIG = Path(__file__).resolve().parents[2] / "conf" / "scanbot_global.yaml"
METRICS = ("update", "frames", "low_steps", "reward_mean", "loss_objective", "loss_critic", "loss_entropy")
MAX_GRAD_NORM = 1.0


class _Head(nn.Module):
    def __init__(self, net: GlobalNet, which: int):
        super().__init__()
        self.net, self.which = net, which

    def forward(self, x):
        return self.net(x)[self.which]


def make_env(cfg) -> GlobalScanEnv:
    """The macro env of the config's ``env`` section (its low-level kitchens: the defaults, on ``env.scenes``)."""
    e = cfg.env
    return GlobalScanEnv(e.scenes, int(e.num_envs), int(e.blocks), int(e.macro_steps), int(e.max_low_steps),
                         float(e.w_e), float(e.w_q), float(e.w_t), seed=int(cfg.seed))


def make_modules(cfg, channels: int):
    blocks, width = int(cfg.env.blocks), int(cfg.model.width)
    actor_net, critic_net = GlobalNet(channels, blocks, width), GlobalNet(channels, blocks, width)
    actor = ProbabilisticActor(TensorDictModule(_Head(actor_net, 0), in_keys=[keys.QUALITY_MAP], out_keys=[keys.LOGITS]),
                               in_keys={"logits": keys.LOGITS, "mask": keys.ACTION_MASK},
                               distribution_class=MaskedCategorical, return_log_prob=True)
    critic = ValueOperator(_Head(critic_net, 1), in_keys=[keys.QUALITY_MAP])
    return actor_net, actor, critic


def train(cfg) -> list[dict]:
    """Run PPO; returns the metric rows (also written to ``<out>/metrics.csv``, one per update)."""
    torch.manual_seed(int(cfg.seed))
    out = Path(cfg.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    env = make_env(cfg)
    channels = env.observation_spec[keys.QUALITY_MAP].shape[-3]
    actor_net, actor, critic = make_modules(cfg, channels)
    p = cfg.ppo
    loss = ClipPPOLoss(actor, critic, clip_epsilon=float(p.clip), entropy_coeff=float(p.entropy_coeff),
                       critic_coeff=float(p.critic_coeff), normalize_advantage=True)
    gae = GAE(gamma=float(p.gamma), lmbda=float(p.lmbda), value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=float(p.lr))
    rows, frames = [], 0
    with open(out / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRICS)
        writer.writeheader()
        try:
            for u in range(int(p.updates)):
                with torch.no_grad():
                    batch = env.rollout(int(p.rollout), actor, break_when_any_done=False)
                    gae(batch)
                flat = batch.reshape(-1)
                frames += flat.numel()
                gen = torch.Generator().manual_seed(int(cfg.seed) * 31 + u)
                logs = ppo_update(loss, opt, loss.parameters(), flat, epochs=int(p.epochs), minibatch=int(p.minibatch),
                                  max_grad_norm=MAX_GRAD_NORM, generator=gen)
                rows.append({"update": u + 1, "frames": frames, "low_steps": int(env._low_steps.sum()),
                             "reward_mean": float(batch["next", keys.REWARD].mean()),
                             **{k: logs[k] for k in METRICS[4:]}})
                writer.writerow(rows[-1])
                f.flush()
                print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()),
                      flush=True)
                torch.save({"kind": "scanbot_global", "net": actor_net.state_dict(), "channels": int(channels),
                            "blocks": int(cfg.env.blocks), "width": int(cfg.model.width), "config": to_container(cfg),
                            "updates": u + 1, "frames": frames}, out / "checkpoints" / "latest.pt")
        finally:
            env.close()
    return rows


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    path = Path(argv.pop(0)) if argv and "=" not in argv[0] else CONFIG
    cfg = load_config(path, argv, schema=path)  # the file is its own schema (not conf/base.yaml)
    train(cfg)


if __name__ == "__main__":
    main()
