"""PPO for ScanBot's global ROI policy on :class:`~imap.scanbot.global_env.GlobalScanEnv`.

``python -m imap.scanbot.train_global conf/scanbot_global.yaml [key=value ...]`` writes, in the run
directory ``out`` (:mod:`imap.rl.rundir`, as the main trainer: locked, checkpoints atomic),
``<out>/checkpoints/latest.pt`` (load it with ``AutoscanPolicy(global_checkpoint=...)``) and
``<out>/metrics.csv`` (a row per update, fsynced, committed with the checkpoint); ``resume=true``
continues an interrupted run exactly. TorchRL ``ClipPPOLoss`` + ``GAE``;
actor and critic are separate :class:`~imap.scanbot.learned_roi.GlobalNet` CNNs on the quality-map
crop; the actor samples from a ``MaskedCategorical`` over the feasible ROI blocks. Each update collects
``ppo.rollout`` macro steps per env from a fresh reset, then runs the PPO update of the main trainer
(:func:`imap.rl.ppo.ppo_update`: shuffled full minibatches from a generator seeded by ``seed`` and
the update, gradient norm clipped to :data:`MAX_GRAD_NORM`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

from imap import keys
from imap.config import load_config, to_container
from imap.rl.checkpoint import CheckpointError, rng_state, save_checkpoint, set_rng_state
from imap.rl.metrics_log import MetricsLog, _restore_metrics
from imap.rl.ppo import ppo_update
from imap.rl.rundir import RunDirError, RunLock, RunPaths, _check_writable, load_latest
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


def _state(cfg, actor_net, critic, opt, channels: int, row: dict) -> dict:
    """The checkpoint: the global net in the form :func:`~imap.scanbot.learned_roi.load_global_policy`
    reads, plus what a resume needs (critic, optimiser, RNG states, the metrics row it commits)."""
    return {"kind": "scanbot_global", "net": actor_net.state_dict(), "channels": int(channels),
            "blocks": int(cfg.env.blocks), "width": int(cfg.model.width), "config": to_container(cfg),
            "updates": int(row["update"]), "frames": int(row["frames"]), "critic": critic.state_dict(),
            "optim": opt.state_dict(), "rng": rng_state(), "row": dict(row)}


def train(cfg) -> list[dict]:
    """Run PPO in the run directory ``cfg.out``; returns the metric rows of this call (also in
    ``<out>/metrics.csv``, one per update).

    The run directory is the main trainer's (:class:`~imap.rl.rundir.RunPaths`): a lock keeps a
    second process out, ``checkpoints/latest.pt`` (with ``latest.prev.pt``) is written atomically
    after every update together with its metrics row, and ``resume=true`` continues from it exactly
    (each update's episodes are seeded from ``seed`` and the update, :meth:`GlobalScanEnv.reseed`).

    Raises:
        RunDirError: the directory is in use, not writable, or holds a run and ``resume`` is not set.
    """
    torch.manual_seed(int(cfg.seed))
    run = RunPaths(Path(cfg.out))
    resuming = bool(cfg.get("resume", False))
    if not resuming and (run.latest.exists() or run.previous.exists()):
        raise RunDirError(f"{run.root} already holds a ScanBot run ({run.latest.name}); pass resume=true to "
                          "continue it or choose another out=")
    try:
        (run.root / "checkpoints").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirError(f"cannot create run directory {run.root}: {err.strerror}; set out= to a writable "
                          "directory") from None
    lock = RunLock(run.root)
    try:
        _check_writable(run.root)
        env = make_env(cfg)
        try:
            return _train(cfg, run, env, resuming)
        finally:
            env.close()
    finally:
        lock.release()


def _train(cfg, run: RunPaths, env: GlobalScanEnv, resuming: bool) -> list[dict]:
    channels = env.observation_spec[keys.QUALITY_MAP].shape[-3]
    actor_net, actor, critic = make_modules(cfg, channels)
    p = cfg.ppo
    loss = ClipPPOLoss(actor, critic, clip_epsilon=float(p.clip), entropy_coeff=float(p.entropy_coeff),
                       critic_coeff=float(p.critic_coeff), normalize_advantage=True)
    gae = GAE(gamma=float(p.gamma), lmbda=float(p.lmbda), value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=float(p.lr))
    start, frames, row = 0, 0, None
    if resuming and (run.latest.exists() or run.previous.exists()):
        ckpt, used = load_latest(run, policy=False)
        if ckpt.get("kind") != "scanbot_global" or "optim" not in ckpt:
            raise RunDirError(f"{used} is not a resumable ScanBot checkpoint (an older one keeps no optimiser); "
                              "train again into another out=")
        actor_net.load_state_dict(ckpt["net"])
        critic.load_state_dict(ckpt["critic"])
        opt.load_state_dict(ckpt["optim"])
        set_rng_state(ckpt["rng"])
        start, frames = int(ckpt["updates"]), int(ckpt["frames"])
        row = _restore_metrics(run.metrics, frames, ckpt.get("row"), fields=METRICS)
    log = MetricsLog(run.root, frames, resuming, row, fields=METRICS, tensorboard=False)
    rows = []
    try:
        for u in tqdm(range(start, int(p.updates)), initial=start, total=int(p.updates), unit="update",
                      disable=not bool(cfg.get("progress", True))):
            env.reseed(int(cfg.seed) * 100_003 + u * 1_009)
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
            # the checkpoint carries its row, then the row goes to metrics.csv: a kill between the
            # two loses neither (a resume restores the row from the checkpoint)
            save_checkpoint(_state(cfg, actor_net, critic, opt, channels, rows[-1]), run.latest, keep_previous=True)
            log.write(rows[-1], frames)
    finally:
        log.close()
    return rows


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    path = Path(argv.pop(0)) if argv and "=" not in argv[0] else CONFIG
    try:
        cfg = load_config(path, argv, schema=path)  # the file is its own schema (not conf/base.yaml)
        train(cfg)
    except (ValueError, RunDirError, CheckpointError) as err:  # ConfigError is a ValueError
        raise SystemExit(f"imap.scanbot.train_global: {str(err).splitlines()[0]}") from None
    except KeyboardInterrupt:
        raise SystemExit("imap.scanbot.train_global: interrupted; resume with resume=true "
                         "(the last checkpoint is intact)") from None


if __name__ == "__main__":
    main()
