"""PPO training of the interactive exploration policy (TorchRL ``ClipPPOLoss`` + ``GAE``).

Data flow: env factories (:func:`imap.factory.env_factory`) → TorchRL collector (:mod:`imap.rl.collect`:
in-process, ``MultiSyncCollector`` over worker processes, or ``RayCollector`` over Ray actors; the
policy runs batched in each worker) → GAE → ``ClipPPOLoss`` minibatch epochs (:func:`imap.rl.ppo.ppo_update`)
→ checkpoint / metrics / evaluation, all in this (the learner's) process.

With ``model.masked_actions`` and ``loss.mask_correction: vtrace`` the actions are still sampled
from the masked policy, but the loss trains the unmasked policy: V-trace targets and advantages
(:mod:`imap.rl.vtrace`) replace GAE and the PPO ratio is ``π_θ(a|s) / π_old_mask(a|s)``; see
``docs/masked_ppo.md``.

A run directory (:mod:`imap.rl.rundir`) holds the config, commands and resumes, ``metrics.csv`` and
``tb/`` (:mod:`imap.rl.metrics_log`), the trackers (:mod:`imap.rl.trackers`), ``checkpoints/latest.pt``
with ``latest.prev.pt`` and ``best.pt`` (:mod:`imap.rl.checkpoint`) and ``train.lock``.
``train(cfg, resume=run_dir)`` continues exactly from ``latest.pt``: each checkpoint carries its
metrics row, so after any kill ``metrics.csv`` and TensorBoard hold the same rows, each once. With
``device: cuda`` the learner runs there and the collectors and evaluation run a CPU copy of the
policy that receives the weights after every update. See ``docs/run_safety.md``.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from imap import keys
from imap.config import ConfigError, to_container
from imap.factory import world_options
from imap.keys import EMBEDDING, HIDDEN, LOGITS
from imap.models.policy import PolicyModules  # noqa: F401 (annotations)
from imap.rl.advantage import estimate_advantages
from imap.rl.checkpoint import check_same_network, load_state, rng_state, save_checkpoint, set_rng_state
from imap.rl.checks import (COLLECTOR_BACKENDS, MASK_CORRECTIONS, collector_backend, learner_device,  # noqa: F401
                             mask_correction, preflight)
from imap.rl.collect import make_collector
from imap.rl.cpu import CpuMonitor, available_cpus
from imap.rl.diagnostics import action_stats, episode_stats, evaluate
from imap.rl.metrics_log import METRIC_FIELDS, MetricsLog, _csv_row, _read_rows, _restore_metrics  # noqa: F401
from imap.rl.modules import actor_copy, build_modules, obs_shape as _obs_shape  # noqa: F401 (re-exported)
from imap.rl.ppo import ppo_update
from imap.rl.progress import Progress
from imap.rl.rundir import (COMMANDS_FILE, RunDirError, RunLock, RunPaths, _check_writable, _record_command,  # noqa: F401
                            _record_resume, _save_config, load_latest, new_run_dir, resume_config)
from imap.rl.stops import (TrainingInterrupted, WorkerDied, _end_children, _shut_down_dead, _stop_on_signals,  # noqa: F401
                           _takes_timeout, _worker_death, _workers_ignore_sigint)
from imap.rl.vtrace import feasible_mass

FORMAT = "imap-train/2"
"""Training checkpoint format: tensors and plain data only (loads with ``weights_only=True``)."""

atomic_save = save_checkpoint  # the name this module used before imap.rl.checkpoint existed


class Trainer:
    """Owns the modules, the loss, the optimiser and the run directory of one training run."""

    def __init__(self, cfg, run: RunPaths):
        self.cfg, self.run = cfg, run
        t = cfg.train
        self.correction = mask_correction(cfg)
        # the recipe seeds the global RNGs (library code uses local generators); checkpoints save
        # and restore all three
        torch.manual_seed(int(cfg.seed))
        np.random.seed(int(cfg.seed))
        import random

        random.seed(int(cfg.seed))
        # the learner's modules on its device; the collectors and the evaluation run a CPU copy
        # (``actor``) that receives the weights after every update (the same modules on the CPU)
        self.device = learner_device(cfg)
        self.modules = build_modules(cfg)
        self.actor = actor_copy(self.modules, cfg, self.device)
        self.modules.to(self.device)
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
        self.time_s = 0.0  # wall time of the training so far (continues across resumes)
        self.last = {"episode_return": float("nan"), "object_coverage": float("nan"),
                     "position_coverage": float("nan")}
        # torch threads of an update: as many as torch would use, but no more than the CPUs this
        # process may run on (affinity, cgroup quota); lowered per update while others use cores
        self.threads = max(1, min(torch.get_num_threads(), available_cpus()))
        from imap.envs.kitchen_env import world_config

        self._actions = world_config(world_options(cfg.env)).actions

    # ------------------------------------------------------------------ checkpoints
    def state(self, row: dict | None = None) -> dict:
        """Everything a resume needs, as tensors and plain data (``weights_only=True`` loads it);
        ``row`` is this batch's metrics row, committed with the checkpoint."""
        # the CPU copy's weights (equal to the learner's after each update): checkpoints load on any machine
        return {"format": FORMAT, "modules": self.actor.state_dict(), "optim": self.optim.state_dict(),
                "frames": self.frames, "batches": self.batches, "best_eval": float(self.best_eval),
                "time_s": float(self.time_s), "rng": rng_state(), "config": to_container(self.cfg),
                "last": dict(self.last), "row": dict(row) if row is not None else None}

    def load(self, ckpt: dict, where: str | Path = "the checkpoint") -> None:
        """Restore :meth:`state` (or an older checkpoint's). Refuses a checkpoint whose ``model.*``
        config differs from this trainer's (one-line :class:`~imap.rl.checkpoint.CheckpointError`)."""
        check_same_network(ckpt["config"], to_container(self.cfg), where)
        load_state(self.modules, ckpt["modules"], where)
        self.push_weights()
        self.optim.load_state_dict(ckpt["optim"])  # (its state follows the parameters' device)
        self.frames, self.batches, self.best_eval = int(ckpt["frames"]), int(ckpt["batches"]), float(ckpt["best_eval"])
        self.time_s = float(ckpt.get("time_s", 0.0))
        # an older checkpoint: torch_rng / numpy_rng
        set_rng_state(ckpt.get("rng") or {"torch": ckpt.get("torch_rng"), "numpy": ckpt.get("numpy_rng")})
        self.last = dict(ckpt.get("last", self.last))

    def learning_rate(self) -> float:
        """``train.lr``, or with ``train.anneal_lr`` decayed linearly to 0 over ``train.frames``
        (CleanRL's schedule), from the frames trained before the coming update."""
        t = self.cfg.train
        lr = float(t.lr)
        if bool(t.anneal_lr):
            lr *= max(0.0, 1.0 - self.frames / int(t.frames))
        return lr

    def set_learning_rate(self) -> float:
        """Apply :meth:`learning_rate` to the optimiser (also after a resume that changed
        ``train.lr``: the optimiser state from the checkpoint carries the old one)."""
        lr = self.learning_rate()
        for group in self.optim.param_groups:
            group["lr"] = lr
        return lr

    # ------------------------------------------------------------------ collection
    def make_collector(self, total_frames: int):
        """The collector of this run's config (:func:`imap.rl.collect.make_collector`), seeded by the
        batches so far, running the CPU copy of the policy."""
        return make_collector(self.cfg, self.actor.collect_policy, self.batches, total_frames, self.threads)

    def push_weights(self) -> None:
        """The learner's weights into the CPU copy the collectors and the evaluation run (nothing to
        do when the learner is on the CPU: they are the same modules)."""
        if self.actor is not self.modules:
            self.actor.copy_weights_from(self.modules)

    # ------------------------------------------------------------------ update
    def advantages(self, batch: TensorDict) -> None:
        """GAE (or V-trace with ``loss.mask_correction: vtrace``) over ``batch`` (B, T), writing
        ``advantage``, ``value_target`` and ``state_value`` (:mod:`imap.rl.advantage`)."""
        corr = self.correction
        estimate_advantages(batch, self.modules.value, gamma=float(self.cfg.train.gamma),
                            lmbda=float(self.cfg.train.lmbda), correction=corr,
                            sample_log_prob=self.loss.tensor_keys.sample_log_prob,
                            rho_bar=float(self.cfg.loss.rho_bar) if corr == "vtrace" else 1.0,
                            c_bar=float(self.cfg.loss.c_bar) if corr == "vtrace" else 1.0)

    def update(self, batch: TensorDict) -> dict:
        """Advantages over the batch (B, T), then PPO epochs: over shuffled steps, or with a recurrent
        model (``model.memory: gru``) over shuffled sequences of ``train.sequence`` steps of one env,
        each started from the GRU state stored at its first step (the state the collecting policy
        had there) and restarted from zeros where ``is_init`` marks an episode start inside it."""
        t = self.cfg.train
        batch = batch.exclude(HIDDEN, EMBEDDING, ("next", HIDDEN), ("next", EMBEDDING))
        if batch.device != self.device:
            batch = batch.to(self.device, non_blocking=True)
        T = batch.shape[-1]
        batch = batch.reshape(-1, T)
        self.advantages(batch)
        if self.modules.recurrent:
            L = int(t.sequence)
            if T % L:
                raise ConfigError(f"train.sequence ({L}) must divide the rollout length ({T} steps per env)")
            # the primer gives zeros at every reset; make sure no stored state crosses an episode start
            state, init = batch.get(keys.RECURRENT_STATE), batch.get(keys.IS_INIT)
            batch.set(keys.RECURRENT_STATE, torch.where(init.unsqueeze(-1), 0.0, state))
            data = batch.exclude(("next", keys.RECURRENT_STATE)).reshape(-1, L)  # rows: L steps of one env
        else:
            data = batch.reshape(-1)
        logs: dict[str, float] = {}
        self.last_advantage = data.get("advantage").detach().to("cpu", copy=True)  # (N,) before the update
        if LOGITS in data.keys() and keys.ACTION_MASK in data.keys():
            # how much of the unmasked policy lies on feasible actions (with masking: ρ before truncation)
            logs["feasible_mass"] = float(feasible_mass(data.get(LOGITS), data.get(keys.ACTION_MASK)).mean())
        gen = torch.Generator().manual_seed(int(self.cfg.seed) * 31 + self.batches)
        logs.update(ppo_update(self.loss, self.optim, self.modules.parameters(), data, epochs=int(t.epochs),
                               minibatch=int(t.minibatch), max_grad_norm=float(t.max_grad_norm), generator=gen))
        self.push_weights()
        return logs

    def action_stats(self, batch: TensorDict) -> dict:
        """:func:`imap.rl.diagnostics.action_stats` of ``batch`` with the last update's advantages."""
        return action_stats(batch, self._actions, self.cfg.reward, getattr(self, "last_advantage", None))

    episode_stats = staticmethod(episode_stats)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        """The fixed evaluation episodes of the CPU copy (:func:`imap.rl.diagnostics.evaluate`; with
        ``train.eval_video`` the first is filmed into the run's ``videos/``)."""
        return evaluate(self.cfg, self.actor.policy, run_root=self.run.root, frames=self.frames)


# --------------------------------------------------------------------------- training
def train(cfg, resume: str | Path | None = None, progress: bool = True, command: list[str] | None = None) -> RunPaths:
    """Train PPO as configured; returns the run directory. See the module docstring.

    With ``resume``, ``cfg`` should be the run's own ``config.yaml`` (with any explicit overrides,
    e.g. a larger ``train.frames``): :func:`resume_config` makes it. Everything that can be checked
    without the simulator is checked before a run directory is made; a new run that fails or is
    interrupted before its first checkpoint removes its directory. ``command`` (the command line,
    ``imap-train`` passes its own) is recorded in ``commands.jsonl``, one line per start and resume.

    Raises:
        ConfigError: a bad config. RunDirError: the run directory is in use or not writable.
        CheckpointError: a checkpoint cannot be read or written. TrainingInterrupted: SIGINT/SIGTERM.
    """
    preflight(cfg)
    with _stop_on_signals() as interrupted:
        if resume is not None:
            run = RunPaths(Path(resume))
            if not run.root.is_dir():
                raise FileNotFoundError(f"cannot resume: no checkpoint at {run.latest} (no such run directory)")
        else:
            run = new_run_dir(cfg)
        try:
            lock = RunLock(run.root)
            _check_writable(run.root)
            if command is not None:
                _record_command(run, command)
        except BaseException:
            if resume is None:
                shutil.rmtree(run.root, ignore_errors=True)
            raise
        at = {"frames": 0, "checkpoint": None}  # where the run is, for the message of an interrupt
        try:
            return _train(cfg, run, resume is not None, progress, interrupted, at)
        except BaseException as err:
            stop = err
            if interrupted and not isinstance(err, TrainingInterrupted):  # a signal outside the training loop
                stop = TrainingInterrupted(run.root, at["frames"], at["checkpoint"], interrupted[0])
            if resume is None and not run.latest.exists():  # nothing to resume: leave no empty run behind
                shutil.rmtree(run.root, ignore_errors=True)
                if isinstance(stop, (TrainingInterrupted, WorkerDied)):
                    stop.removed = True
            if stop is err:
                raise
            raise stop from None
        finally:
            lock.release()


def _start(trainer: Trainer, run: RunPaths, resuming: bool) -> MetricsLog:
    """Restore a resumed run (weights, optimiser, RNGs, frames, metrics cut back to its checkpoint)
    or save a new run's config; the metrics log, open at the run's frames."""
    row_at_checkpoint = None
    if resuming:
        ckpt, used = load_latest(run)
        trainer.load(ckpt, used)
        row_at_checkpoint = _restore_metrics(run.metrics, trainer.frames, ckpt.get("row"))
        if "time_s" not in ckpt and row_at_checkpoint is not None:  # an older checkpoint: its row has it
            trainer.time_s = float(row_at_checkpoint.get("time_s") or 0.0)
        _record_resume(run, ckpt["config"], trainer.cfg, trainer.frames, used)
    else:
        _save_config(run, trainer.cfg)
    from imap.rl.trackers import Trackers

    return MetricsLog(run.root, trainer.frames, resuming, row_at_checkpoint,
                      trackers=Trackers(run.root, trainer.cfg, resuming))


class _Clock:
    """Wall times of the loop: the run's training time (continuing across resumes) and each
    batch's collection and update rates."""

    def __init__(self, time_before: float):
        self.time_before, self.start = time_before, time.perf_counter()
        self.prev = self.collected = self.start

    def rates(self, n: int) -> dict:
        """The row's timings of a batch of ``n`` frames, collected at ``self.collected``, updated now."""
        now = time.perf_counter()
        return {"fps": n / (now - self.prev), "collect_fps": n / max(self.collected - self.prev, 1e-9),
                "update_fps": n / max(now - self.collected, 1e-9)}


def _learn(trainer: Trainer, batch: TensorDict, monitor: CpuMonitor, clock: _Clock):
    """One update on a collected batch; the frames, batches and time advanced; the batch's metrics
    row (without evaluation) and the CPU load seen during its collection."""
    lr = trainer.set_learning_rate()
    # an update's threads on cores that other processes also use wait for each other at every
    # barrier; train.adapt_threads uses only the cores others left free during the collection
    # (imap.rl.cpu), at the price of bitwise reproducibility (the results depend on the thread count)
    load = monitor.sample()
    torch.set_num_threads(monitor.threads(trainer.threads, load) if trainer.cfg.train.adapt_threads else trainer.threads)
    stats = trainer.update(batch)
    stats.update(trainer.action_stats(batch), threads=torch.get_num_threads(), cpu_others=round(load.others, 2))
    torch.set_num_threads(trainer.threads)
    n = batch.numel()
    rates = clock.rates(n)
    trainer.frames, trainer.batches = trainer.frames + n, trainer.batches + 1
    trainer.time_s = clock.time_before + (time.perf_counter() - clock.start)
    ep = trainer.episode_stats(batch)
    trainer.last.update({k: ep[k] for k in trainer.last if k in ep})
    return {"frames": trainer.frames, "batch": trainer.batches, "time_s": round(trainer.time_s, 2), **rates, "lr": lr,
            "episodes": ep["episodes"], **trainer.last, **stats}, load


def _evaluate_and_save(trainer: Trainer, run: RunPaths, row: dict, next_eval: float,
                       trackers=None) -> tuple[float, bool]:
    """Evaluate when the run reaches ``next_eval`` (or its end), adding the figures to ``row``; save
    ``latest.pt`` (with ``row``) every ``train.checkpoint_every`` batches, at the end and when the
    evaluation improved (then ``best.pt`` too). Returns the next evaluation's frames and whether a
    checkpoint was written."""
    t = trainer.cfg.train
    total, every = int(t.frames), int(t.eval_every)
    improved = False
    if trainer.frames >= min(next_eval, total):
        ev = trainer.evaluate()
        if (video := ev.pop("eval_video", None)) is not None and trackers is not None:
            trackers.log_video(video, trainer.frames)  # W&B / MLflow; the file stays in the run's videos/
        row.update(ev)
        next_eval += every if every > 0 else 0
        if improved := ev["eval_return"] > trainer.best_eval:
            trainer.best_eval = ev["eval_return"]
    # the checkpoint carries its row: a kill between the two loses neither (see _restore_metrics);
    # best.pt is always a copy of a latest.pt, so it is a state the run really passed through
    saved = improved or trainer.batches % int(t.checkpoint_every) == 0 or trainer.frames >= total
    if saved:
        state = trainer.state(row)
        save_checkpoint(state, run.latest, keep_previous=True)
        if improved:
            save_checkpoint(state, run.best)
    return next_eval, saved


def _train(cfg, run: RunPaths, resuming: bool, progress: bool, interrupted: list[int], at: dict) -> RunPaths:
    """The training loop: collect a batch, update, push the weights, log, evaluate, checkpoint."""
    trainer = Trainer(cfg, run)
    log = _start(trainer, run, resuming)
    at.update(frames=trainer.frames, checkpoint=trainer.frames if resuming else None)
    total, every = int(cfg.train.frames), int(cfg.train.eval_every)  # eval_every 0: only at the end
    if total <= trainer.frames:
        log.close()
        print(f"nothing to do: {trainer.frames} of {total} frames done in {run.root}")
        return run
    collector, bar, stop = None, None, None
    in_collector = True  # an error now comes from the collector (its workers), not the learner
    try:
        collector = trainer.make_collector(total - trainer.frames)
        bar = Progress(total, trainer.frames, progress)
        next_eval = (trainer.frames // every + 1) * every if every > 0 else math.inf
        monitor, clock = CpuMonitor(), _Clock(trainer.time_s)
        for batch in collector:
            in_collector, clock.collected = False, time.perf_counter()
            row, load = _learn(trainer, batch, monitor, clock)
            at["frames"] = trainer.frames
            in_collector = True
            collector.update_policy_weights_()
            in_collector = False
            next_eval, saved = _evaluate_and_save(trainer, run, row, next_eval, log.trackers)
            if saved:
                at["checkpoint"] = trainer.frames
            log.write(row, trainer.frames)
            bar.show(batch.numel(), row, trainer.last, load, trainer.threads)
            clock.prev = time.perf_counter()
            if trainer.frames >= total:
                break
            in_collector = True
    except BaseException as err:
        if interrupted:
            stop = TrainingInterrupted(run.root, trainer.frames, at["checkpoint"], interrupted[0])
        elif in_collector and isinstance(err, Exception) and (detail := _worker_death(err, collector)) is not None:
            stop = WorkerDied(run.root, trainer.frames, at["checkpoint"], detail)
            if collector is not None:
                _shut_down_dead(collector)
            collector = None
        else:
            raise
    finally:
        for close in (lambda: bar is not None and bar.close(), lambda: collector is not None and collector.shutdown(),
                      log.close):
            try:
                close()
            except Exception:
                if not interrupted:
                    raise
    if stop is not None:
        raise stop
    print(f"trained {trainer.frames} frames in {trainer.time_s / 60:.1f} min; "
          f"best eval return {trainer.best_eval:.3f}\n"
          f"run directory: {run.root}\n  config {run.config.name}, metrics {run.metrics.name}, TensorBoard tb/, "
          f"checkpoints {run.latest.relative_to(run.root)} and {run.best.relative_to(run.root)}")
    return run
