"""PPO training of the interactive exploration policy (TorchRL ``ClipPPOLoss`` + ``GAE``).

Data flow: env factories (:func:`imap.factory.env_factory`, from the config's ``env``, ``reward``,
``mapping`` and ``model`` sections) → TorchRL collector (in-process for one worker,
``MultiSyncCollector`` over worker processes otherwise; the policy runs batched in each worker) →
GAE → ``ClipPPOLoss`` minibatch epochs (:func:`imap.rl.ppo.ppo_update`) → checkpoint / metrics /
evaluation (its env from :func:`imap.factory.build_env` too).

With ``model.masked_actions`` and ``loss.mask_correction: vtrace`` the actions are still sampled
from the masked policy, but the loss trains the unmasked policy: V-trace targets and advantages
(:mod:`imap.rl.vtrace`) replace GAE and the PPO ratio is ``π_θ(a|s) / π_old_mask(a|s)``; see
``docs/masked_ppo.md``.

A run directory holds ``config.yaml`` (resolved), ``metrics.csv``, ``tb/`` (TensorBoard),
``checkpoints/latest.pt`` and ``checkpoints/best.pt`` (best by evaluation return), all written
atomically. ``train(cfg, resume=run_dir)`` continues from ``latest.pt`` with the frame count,
optimiser and RNG state restored; metric rows written after that checkpoint are dropped, so a
crash or ``kill -9`` loses at most one batch and duplicates nothing.
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.weight_update import SharedMemWeightSyncScheme
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from tqdm import tqdm

from imap import keys
from imap.config import ConfigError, to_container
from imap.factory import TRAINING_EXCLUDE, build_env, env_factory, world_options
from imap.keys import HIDDEN, LOGITS, STATE_VALUE as VALUE_KEY
from imap.models.policy import PolicyModules, make_policy
from imap.rl.ppo import ppo_update
from imap.rl.vtrace import feasible_mass, log_importance_ratio, vtrace_targets

METRIC_FIELDS = ["frames", "batch", "time_s", "fps", "collect_fps", "update_fps", "loss_objective", "loss_critic",
                 "loss_entropy", "entropy", "kl_approx", "clip_fraction", "explained_variance", "lr",
                 "episode_return", "object_coverage", "position_coverage", "episodes",
                 "eval_return", "eval_object_coverage", "eval_position_coverage", "feasible_mass"]
MASK_CORRECTIONS = ("none", "vtrace")


@dataclass
class RunPaths:
    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def tb(self) -> Path:
        return self.root / "tb"

    @property
    def latest(self) -> Path:
        return self.root / "checkpoints" / "latest.pt"

    @property
    def best(self) -> Path:
        return self.root / "checkpoints" / "best.pt"


def atomic_save(obj, path: Path) -> None:
    """``torch.save`` to a temporary file, fsync, then rename: a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def new_run_dir(cfg) -> RunPaths:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(cfg.run_dir) / f"{cfg.name}__{cfg.seed}__{stamp}"
    k = 1
    while root.exists():
        k += 1
        root = Path(cfg.run_dir) / f"{cfg.name}__{cfg.seed}__{stamp}-{k}"
    root.mkdir(parents=True)
    return RunPaths(root)


def _obs_shape(cfg) -> tuple[int, tuple[int, int], int]:
    """(channels, (H, W), n_actions) of the training observation for ``cfg``."""
    from imap.sim.world import WorldConfig
    from imap.envs.kitchen_env import world_config

    wc: WorldConfig = world_config(world_options(cfg.env))
    return 3 + len(wc.affordances), (wc.camera.height, wc.camera.width), len(wc.actions)


def mask_correction(cfg) -> str:
    """``loss.mask_correction`` of ``cfg``, checked: ``none`` or ``vtrace`` (which needs masking)."""
    corr = str(OmegaConf.select(cfg, "loss.mask_correction", default="none"))
    if corr not in MASK_CORRECTIONS:
        raise ConfigError(f"loss.mask_correction must be one of {', '.join(MASK_CORRECTIONS)}, got {corr!r}")
    if corr == "vtrace" and not bool(cfg.model.masked_actions):
        raise ConfigError("loss.mask_correction=vtrace corrects for sampling from the masked policy, so it needs "
                          "model.masked_actions=true (without masking, behaviour and target policy are the same: "
                          "use loss.mask_correction=none)")
    for key in ("rho_bar", "c_bar"):
        if corr == "vtrace" and not float(cfg.loss[key]) > 0:
            raise ConfigError(f"loss.{key} must be positive, got {cfg.loss[key]}")
    return corr


def build_modules(cfg) -> PolicyModules:
    c, hw, n = _obs_shape(cfg)
    return make_policy(c, hw, n, to_container(cfg.model), obs_key=None)


class Trainer:
    """Owns the modules, the loss, the optimiser and the run directory of one training run."""

    def __init__(self, cfg, run: RunPaths):
        self.cfg, self.run = cfg, run
        t = cfg.train
        self.correction = mask_correction(cfg)
        torch.manual_seed(int(cfg.seed))
        self.modules = build_modules(cfg)
        # with the V-trace correction the loss trains the unmasked policy: its log-probability over
        # the stored (masked, behaviour) ``action_log_prob`` is the ratio π_θ / π_old_mask
        actor = self.modules.target_policy if self.correction == "vtrace" else self.modules.policy
        self.loss = ClipPPOLoss(actor, self.modules.value_head, clip_epsilon=float(t.clip),
                                entropy_bonus=True, entropy_coeff=float(t.entropy_coef),
                                critic_coeff=float(t.critic_coef), loss_critic_type="l2", normalize_advantage=True)
        # fused: one kernel for all 1.2M parameters (the per-tensor loop cost ~9 % of an update)
        self.optim = torch.optim.Adam(self.modules.parameters(), lr=float(t.lr), eps=1e-5, fused=True)
        self.frames, self.batches = 0, 0
        self.best_eval = -math.inf
        self.last = {"episode_return": float("nan"), "object_coverage": float("nan"),
                     "position_coverage": float("nan")}

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        return {"modules": self.modules.state_dict(), "optim": self.optim.state_dict(), "frames": self.frames,
                "batches": self.batches, "best_eval": self.best_eval, "torch_rng": torch.get_rng_state(),
                "numpy_rng": np.random.get_state(), "config": to_container(self.cfg), "last": self.last}

    def load(self, ckpt: dict) -> None:
        self.modules.load_state_dict(ckpt["modules"])
        self.optim.load_state_dict(ckpt["optim"])
        self.frames, self.batches, self.best_eval = ckpt["frames"], ckpt["batches"], ckpt["best_eval"]
        torch.set_rng_state(ckpt["torch_rng"])
        self.last = ckpt.get("last", self.last)

    # ------------------------------------------------------------------ collection
    def make_collector(self, total_frames: int):
        cfg, t = self.cfg, self.cfg.train
        n_envs, n_workers = int(cfg.env.num_envs), max(1, int(cfg.env.num_workers))
        if n_envs % n_workers:
            raise ValueError(f"env.num_envs ({n_envs}) must be a multiple of env.num_workers ({n_workers})")
        per = n_envs // n_workers
        frames_per_batch = n_envs * int(t.steps_per_env)
        # a fresh seed per (run seed, batch): resumed runs do not replay the episodes already seen
        base_seed = int(cfg.seed) * 100_003 + self.batches * 1_009
        # each worker, and each kitchen in it, cycles through its own share of the scenes, so that
        # scene caches hold them all (a rebuild costs ~0.2 s); together they cover every scene
        from imap.sim.scenes import resolve_scenes

        names = resolve_scenes(to_container(cfg.env)["scenes"])
        shares = [names[w::n_workers] if len(names) >= n_envs else names for w in range(n_workers)]
        factories = [env_factory(cfg, num_envs=per, seed=base_seed + 7919 * i, env={"scenes": shares[i]},
                                 exclude=TRAINING_EXCLUDE, partition_scenes=True) for i in range(n_workers)]
        if n_workers == 1:
            return Collector(factories[0], self.modules.collect_policy,
                             frames_per_batch=frames_per_batch, total_frames=total_frames)
        threads = torch.get_num_threads()
        # atomic: workers copy the weights on update_policy_weights_(), never read them mid-step
        collector = MultiSyncCollector(factories, self.modules.collect_policy, frames_per_batch=frames_per_batch,
                                       total_frames=total_frames, cat_results="stack",
                                       weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
        # the collector lowers this process's torch threads to leave cores to its workers; in a
        # synchronous collector the workers are idle while we update, so take the cores back
        torch.set_num_threads(threads)
        return collector

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def advantages(self, batch: TensorDict) -> None:
        """GAE over ``batch`` (B, T), writing ``advantage``, ``value_target`` and ``state_value``
        (V-trace instead with ``loss.mask_correction: vtrace``).

        Same result as TorchRL's ``GAE`` module (tested), with fewer value passes: the values of
        the observations come from the collection (``collect_policy`` writes ``state_value`` with
        the same weights) when present; the value of ``next`` observation t is the value of
        observation t + 1 unless the episode ended at t, so only the last step and episode ends
        need a pass over their ``next`` observation.
        """
        from torchrl.objectives.value.functional import generalized_advantage_estimate

        B, T = batch.shape
        value = self.modules.value
        if VALUE_KEY in batch.keys():
            v = batch.get(VALUE_KEY)
        else:
            v = value(batch.select(*value.in_keys).reshape(-1))[VALUE_KEY].reshape(B, T, 1)
        nxt = batch.get("next")
        done = nxt.get(keys.DONE)
        terminated = nxt.get(keys.TERMINATED)
        v_next = torch.empty_like(v)
        v_next[:, :-1] = v[:, 1:]
        need = done.squeeze(-1).clone()
        need[:, -1] = True
        if need.any():
            sub = nxt[need].select(*value.in_keys)
            v_next[need] = value(sub)[VALUE_KEY]
        gamma, lmbda = float(self.cfg.train.gamma), float(self.cfg.train.lmbda)
        if self.correction == "vtrace":
            if LOGITS not in batch.keys():
                raise KeyError(f"loss.mask_correction=vtrace needs the collected {LOGITS!r} (written by collect_policy)")
            log_rho = log_importance_ratio(batch.get(LOGITS), batch.get(keys.ACTION),
                                           batch.get(self.loss.tensor_keys.sample_log_prob)).unsqueeze(-1)
            target, adv = vtrace_targets(v, v_next, nxt.get(keys.REWARD), done, log_rho, gamma, lmbda,
                                         float(self.cfg.loss.rho_bar), float(self.cfg.loss.c_bar), terminated=terminated)
        else:
            adv, target = generalized_advantage_estimate(gamma, lmbda, v, v_next, nxt.get(keys.REWARD), done,
                                                         terminated, time_dim=-2)
        batch.set(keys.ADVANTAGE, adv)
        batch.set(keys.VALUE_TARGET, target)
        batch.set(VALUE_KEY, v)

    def update(self, batch: TensorDict) -> dict:
        t = self.cfg.train
        batch = batch.exclude(HIDDEN, ("next", HIDDEN))
        T = batch.shape[-1]
        batch = batch.reshape(-1, T)
        self.advantages(batch)
        data = batch.reshape(-1)
        logs: dict[str, float] = {}
        if LOGITS in data.keys() and keys.ACTION_MASK in data.keys():
            # how much of the unmasked policy lies on feasible actions (with masking: ρ before truncation)
            logs["feasible_mass"] = float(feasible_mass(data.get(LOGITS), data.get(keys.ACTION_MASK)).mean())
        gen = torch.Generator().manual_seed(int(self.cfg.seed) * 31 + self.batches)
        logs.update(ppo_update(self.loss, self.optim, self.modules.parameters(), data, epochs=int(t.epochs),
                               minibatch=int(t.minibatch), max_grad_norm=float(t.max_grad_norm), generator=gen))
        return logs

    @staticmethod
    def episode_stats(batch: TensorDict) -> dict:
        done = batch.get(("next", keys.DONE)).squeeze(-1)
        if not done.any():
            return {"episodes": 0}
        nxt = batch.get("next")
        return {"episodes": int(done.sum()),
                "episode_return": float(nxt.get(keys.EPISODE_REWARD)[done].mean()),
                "object_coverage": float(nxt.get(keys.OBJECT_COVERAGE)[done].mean()),
                "position_coverage": float(nxt.get(keys.POSITION_COVERAGE)[done].mean())}

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        """Fixed episodes on the evaluation scenes: the same episode seeds and the same action-sampling
        seed every time, so evaluations differ only through the policy. Actions are sampled (the
        argmax of an untrained or entropic discrete policy repeats one action forever)."""
        cfg, t = self.cfg, self.cfg.train
        env = build_env(cfg, num_envs=int(t.eval_episodes), seed=12345, env={"scenes": t.eval_scenes},
                        exclude=TRAINING_EXCLUDE)
        try:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM), torch.random.fork_rng():
                torch.manual_seed(2024)
                td = env.rollout(int(cfg.env.max_steps), self.modules.policy, break_when_any_done=True)
            last = td[..., -1].get("next")
            return {"eval_return": float(last.get(keys.EPISODE_REWARD).mean()),
                    "eval_object_coverage": float(last.get(keys.OBJECT_COVERAGE).mean()),
                    "eval_position_coverage": float(last.get(keys.POSITION_COVERAGE).mean())}
        finally:
            env.close()


def _truncate_metrics(path: Path, frames: int) -> None:
    """Drop metric rows written after the checkpoint we resume from."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["frames"]) <= frames]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        w.writeheader()
        w.writerows(rows)


def resume_config(run_dir: str | Path, overrides=(), schema: str | Path | None = None):
    """The saved config of ``run_dir`` with ``overrides`` applied (``resume=`` itself dropped)."""
    from imap.config import load_config

    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise FileNotFoundError(f"cannot resume: no checkpoint at {Path(run_dir) / 'checkpoints' / 'latest.pt'} "
                                f"(and no config.yaml)")
    overrides = [o for o in overrides if not o.startswith("resume=")] + [f"resume={run_dir}"]
    return load_config(path, overrides, schema=schema)


def train(cfg, resume: str | Path | None = None, progress: bool = True) -> RunPaths:
    """Train PPO as configured; returns the run directory. See the module docstring.

    With ``resume``, ``cfg`` should be the run's own ``config.yaml`` (with any explicit overrides,
    e.g. a larger ``train.frames``): :func:`resume_config` makes it.
    """
    mask_correction(cfg)  # a bad loss section fails before a run directory is made
    if resume is not None:
        run = RunPaths(Path(resume))
        if not run.latest.exists():
            raise FileNotFoundError(f"cannot resume: no checkpoint at {run.latest}")
        # ``cfg`` is the run's saved config (plus explicit overrides, see imap.cli.train)
    else:
        run = new_run_dir(cfg)
        OmegaConf.save(cfg, run.config, resolve=True)
    trainer = Trainer(cfg, run)
    if resume is not None:
        trainer.load(torch.load(run.latest, weights_only=False))
        _truncate_metrics(run.metrics, trainer.frames)
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run.tb), purge_step=trainer.frames if resume is not None else None)
    new_file = not run.metrics.exists()
    csv_f = open(run.metrics, "a", newline="")
    csv_w = csv.DictWriter(csv_f, fieldnames=METRIC_FIELDS)
    if new_file:
        csv_w.writeheader()
    total = int(cfg.train.frames)
    remaining = total - trainer.frames
    if remaining <= 0:
        print(f"nothing to do: {trainer.frames} of {total} frames done in {run.root}")
        return run
    collector = trainer.make_collector(remaining)
    bar = tqdm(total=total, initial=trainer.frames, unit="frame", disable=not progress, dynamic_ncols=True)
    every = int(cfg.train.eval_every)  # 0: only the final evaluation
    next_eval = (trainer.frames // every + 1) * every if every > 0 else float("inf")
    t_start, t_prev = time.perf_counter(), time.perf_counter()
    try:
        for batch in collector:
            t_collected = time.perf_counter()
            stats = trainer.update(batch)
            t_updated = time.perf_counter()
            n = batch.numel()
            trainer.frames += n
            trainer.batches += 1
            collector.update_policy_weights_()
            ep = trainer.episode_stats(batch)
            for k in ("episode_return", "object_coverage", "position_coverage"):
                if k in ep:
                    trainer.last[k] = ep[k]
            row = {"frames": trainer.frames, "batch": trainer.batches, "time_s": round(t_updated - t_start, 2),
                   "fps": n / (t_updated - t_prev), "collect_fps": n / max(t_collected - t_prev, 1e-9),
                   "update_fps": n / max(t_updated - t_collected, 1e-9), "lr": trainer.optim.param_groups[0]["lr"],
                   "episodes": ep["episodes"], **trainer.last, **stats}
            if trainer.frames >= next_eval or trainer.frames >= total:
                ev = trainer.evaluate()
                row.update(ev)
                next_eval += every if every > 0 else 0
                if ev["eval_return"] > trainer.best_eval:
                    trainer.best_eval = ev["eval_return"]
                    atomic_save(trainer.state(), run.best)
            if trainer.batches % int(cfg.train.checkpoint_every) == 0 or trainer.frames >= total:
                atomic_save(trainer.state(), run.latest)
            # metrics after the checkpoint: a crash in between loses the row, never duplicates it
            csv_w.writerow({k: row.get(k, "") for k in METRIC_FIELDS})
            csv_f.flush()
            os.fsync(csv_f.fileno())
            for k, v in row.items():
                if isinstance(v, (int, float)) and k not in ("frames", "batch") and not math.isnan(float(v)):
                    writer.add_scalar(k, v, trainer.frames)
            bar.update(n)
            bar.set_postfix(fps=f"{row['fps']:.0f}", ret=f"{trainer.last['episode_return']:.2f}",
                            OC=f"{trainer.last['object_coverage']:.2f}", PC=f"{trainer.last['position_coverage']:.2f}")
            t_prev = time.perf_counter()
            if trainer.frames >= total:
                break
    finally:
        bar.close()
        collector.shutdown()
        csv_f.close()
        writer.close()
    elapsed = time.perf_counter() - t_start
    print(f"trained {trainer.frames} frames in {elapsed / 60:.1f} min; best eval return {trainer.best_eval:.3f}\n"
          f"run directory: {run.root}\n  config {run.config.name}, metrics {run.metrics.name}, TensorBoard tb/, "
          f"checkpoints {run.latest.relative_to(run.root)} and {run.best.relative_to(run.root)}")
    return run
