"""PPO for ScanBot's global ROI policy on :class:`~imap.scanbot.global_env.GlobalScanEnv`.

``python -m imap.scanbot.train_global conf/scanbot_global.yaml [key=value ...]`` writes
``<out>/checkpoints/latest.pt`` (load it with ``AutoscanPolicy(global_checkpoint=...)``) and
``<out>/metrics.csv``. TorchRL ``ClipPPOLoss`` + ``GAE``; actor and critic are separate
:class:`~imap.scanbot.global_env.GlobalNet` CNNs on the quality-map crop; the actor samples from a
``MaskedCategorical`` over the feasible ROI blocks. Each update collects ``ppo.rollout`` macro steps per
env from a fresh reset.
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

from imap.config import load_config, to_container
from imap.scanbot.global_env import ACTION_MASK, QUALITY_MAP, GlobalNet, GlobalScanEnv

CONFIG = Path(__file__).resolve().parents[2] / "conf" / "scanbot_global.yaml"
METRICS = ("update", "frames", "low_steps", "reward_mean", "loss_objective", "loss_critic", "loss_entropy")


class _Head(nn.Module):
    def __init__(self, net: GlobalNet, which: int):
        super().__init__()
        self.net, self.which = net, which

    def forward(self, x):
        return self.net(x)[self.which]


def make_env(cfg) -> GlobalScanEnv:
    e = cfg.env
    return GlobalScanEnv(e.scenes, int(e.num_envs), int(e.blocks), int(e.macro_steps), int(e.max_low_steps),
                         float(e.w_e), float(e.w_q), float(e.w_t), seed=int(cfg.seed))


def make_modules(cfg, channels: int):
    blocks, width = int(cfg.env.blocks), int(cfg.model.width)
    actor_net, critic_net = GlobalNet(channels, blocks, width), GlobalNet(channels, blocks, width)
    actor = ProbabilisticActor(TensorDictModule(_Head(actor_net, 0), in_keys=[QUALITY_MAP], out_keys=["logits"]),
                               in_keys={"logits": "logits", "mask": ACTION_MASK}, distribution_class=MaskedCategorical,
                               return_log_prob=True)
    critic = ValueOperator(_Head(critic_net, 1), in_keys=[QUALITY_MAP])
    return actor_net, actor, critic


def train(cfg) -> list[dict]:
    """Run PPO; returns the metric rows (also written to ``<out>/metrics.csv``)."""
    torch.manual_seed(int(cfg.seed))
    out = Path(cfg.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    env = make_env(cfg)
    channels = env.observation_spec[QUALITY_MAP].shape[-3]
    actor_net, actor, critic = make_modules(cfg, channels)
    p = cfg.ppo
    loss = ClipPPOLoss(actor, critic, clip_epsilon=float(p.clip), entropy_coeff=float(p.entropy_coeff),
                       critic_coeff=float(p.critic_coeff), normalize_advantage=True)
    gae = GAE(gamma=float(p.gamma), lmbda=float(p.lmbda), value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=float(p.lr))
    rows, frames = [], 0
    try:
        for u in range(int(p.updates)):
            with torch.no_grad():
                batch = env.rollout(int(p.rollout), actor, break_when_any_done=False)
                gae(batch)
            flat = batch.reshape(-1)
            frames += flat.numel()
            parts = {"loss_objective": 0.0, "loss_critic": 0.0, "loss_entropy": 0.0}
            count = 0
            for _ in range(int(p.epochs)):
                for idx in torch.randperm(flat.numel()).split(int(p.minibatch)):
                    ld = loss(flat[idx])
                    total = ld["loss_objective"] + ld["loss_critic"] + ld["loss_entropy"]
                    opt.zero_grad()
                    total.backward()
                    nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                    opt.step()
                    for k in parts:
                        parts[k] += float(ld[k].detach())
                    count += 1
            rows.append({"update": u + 1, "frames": frames, "low_steps": int(env._low_steps.sum()),
                         "reward_mean": float(batch["next", "reward"].mean()),
                         **{k: v / max(count, 1) for k, v in parts.items()}})
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()),
                  flush=True)
            torch.save({"kind": "scanbot_global", "net": actor_net.state_dict(), "channels": int(channels),
                        "blocks": int(cfg.env.blocks), "width": int(cfg.model.width), "config": to_container(cfg),
                        "updates": u + 1, "frames": frames}, out / "checkpoints" / "latest.pt")
    finally:
        env.close()
    with open(out / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRICS)
        w.writeheader()
        w.writerows(rows)
    return rows


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    path = Path(argv.pop(0)) if argv and "=" not in argv[0] else CONFIG
    cfg = load_config(path, argv, schema=path)  # the file is its own schema (not conf/base.yaml)
    train(cfg)


if __name__ == "__main__":
    main()
