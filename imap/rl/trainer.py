"""PPO training of the interactive exploration policy (TorchRL ``ClipPPOLoss`` + ``GAE``).

Data flow: env factories (:func:`imap.factory.env_factory`, from the config's ``env``, ``reward``,
``mapping`` and ``model`` sections) → TorchRL collector (in-process for one worker,
``MultiSyncCollector`` over worker processes otherwise; with ``collector.backend: ray`` TorchRL's
``RayCollector`` over Ray actors on a cluster, :mod:`imap.distributed`; the policy runs batched in
each worker) → GAE → ``ClipPPOLoss`` minibatch epochs (:func:`imap.rl.ppo.ppo_update`) → checkpoint /
metrics / evaluation (its env from :func:`imap.factory.build_env` too), all in this (the learner's)
process.

With ``model.masked_actions`` and ``loss.mask_correction: vtrace`` the actions are still sampled
from the masked policy, but the loss trains the unmasked policy: V-trace targets and advantages
(:mod:`imap.rl.vtrace`) replace GAE and the PPO ratio is ``π_θ(a|s) / π_old_mask(a|s)``; see
``docs/masked_ppo.md``.

A run directory holds ``config.yaml`` (the config in effect, rewritten when a resume changes it),
``resumes.jsonl`` (one line per resume: when, from which checkpoint, what changed), ``metrics.csv``,
``tb/`` (TensorBoard), ``checkpoints/latest.pt`` with the one before it, ``latest.prev.pt``, and
``checkpoints/best.pt`` (best by evaluation return), all written atomically (:mod:`imap.rl.checkpoint`),
and ``train.lock``: while a run trains, a second ``imap-train`` on the same directory is refused.

``train(cfg, resume=run_dir)`` continues from ``latest.pt`` (or, when that file is corrupt,
``latest.prev.pt``, with a one-line warning) with the frame count, optimiser, RNG states (torch,
numpy, Python) and wall time restored. Each checkpoint carries the metrics row of its batch, so a
checkpoint and its row are committed together: on resume, rows after the checkpoint are dropped,
its own row is restored if a kill lost it, and TensorBoard is purged from that step on and given the
row again. After any kill ``metrics.csv`` and TensorBoard hold the same rows, each once; at most the
batches since the last checkpoint are redone. See ``docs/run_safety.md``.
"""

from __future__ import annotations

import math
import shutil
import time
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
from imap.config import ConfigError, to_container, validate
from imap.factory import TRAINING_EXCLUDE, build_env, env_factory, world_options
from imap.keys import EMBEDDING, HIDDEN, LOGITS
from imap.models.policy import PolicyModules  # noqa: F401 (annotations)
from imap.rl.advantage import estimate_advantages
from imap.rl.checkpoint import check_same_network, load_state, rng_state, save_checkpoint, set_rng_state
from imap.rl.cpu import CpuMonitor, available_cpus
from imap.rl.metrics_log import METRIC_FIELDS, MetricsLog, _csv_row, _read_rows, _restore_metrics  # noqa: F401
from imap.rl.modules import build_modules, obs_shape as _obs_shape  # noqa: F401 (re-exported)
from imap.rl.ppo import ppo_update
from imap.rl.rundir import (COMMANDS_FILE, RunDirError, RunLock, RunPaths, _check_writable, _record_command,  # noqa: F401
                            _record_resume, _save_config, load_latest, migrate_config, new_run_dir, resume_config)
from imap.rl.stops import (TrainingInterrupted, WorkerDied, _end_children, _stop_on_signals, _takes_timeout,  # noqa: F401
                           _worker_death, _workers_ignore_sigint)
from imap.rl.vtrace import feasible_mass

MASK_CORRECTIONS = ("none", "vtrace")
COLLECTOR_BACKENDS = ("local", "ray")


FORMAT = "imap-train/2"
"""Training checkpoint format: tensors and plain data only (loads with ``weights_only=True``)."""

atomic_save = save_checkpoint  # the name this module used before imap.rl.checkpoint existed


def preflight(cfg) -> None:
    """Every check that needs no simulator: run before a run directory exists, so a bad config
    leaves nothing behind.

    Raises:
        ConfigError: a value out of range or inconsistent, a bad env/mapping option, an unknown scene.
    """
    validate(cfg)
    mask_correction(cfg)
    collector_backend(cfg)
    from imap.envs.kitchen_env import world_config
    from imap.sim.scenes import resolve_scenes
    from imap.factory import mapping_options
    from imap.transforms.mapping import mapping_config

    for section, check in (("env", lambda: world_config(world_options(cfg.env))),
                           ("train.eval_scenes", lambda: resolve_scenes(to_container(cfg.train)["eval_scenes"])),
                           ("mapping", lambda: mapping_config(mapping_options(cfg.mapping)["mapper"]))):
        try:
            check()
        except (ValueError, TypeError) as err:
            raise ConfigError(f"config section {section}: {str(err).splitlines()[0]}") from None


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


def collector_backend(cfg) -> str:
    """``collector.backend`` of ``cfg``, checked: ``local``, or ``ray`` (which needs the dist extra)."""
    backend = str(OmegaConf.select(cfg, "collector.backend", default="local"))
    if backend not in COLLECTOR_BACKENDS:
        raise ConfigError(f"collector.backend must be one of {', '.join(COLLECTOR_BACKENDS)}, got {backend!r}")
    if backend == "ray":
        from imap.distributed import require_ray

        require_ray("collector.backend=ray")
        if not float(cfg.collector.cpus_per_worker) > 0:
            raise ConfigError(f"collector.cpus_per_worker must be positive, got {cfg.collector.cpus_per_worker}")
    return backend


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
        return {"format": FORMAT, "modules": self.modules.state_dict(), "optim": self.optim.state_dict(),
                "frames": self.frames, "batches": self.batches, "best_eval": float(self.best_eval),
                "time_s": float(self.time_s), "rng": rng_state(), "config": to_container(self.cfg),
                "last": dict(self.last), "row": dict(row) if row is not None else None}

    def load(self, ckpt: dict, where: str | Path = "the checkpoint") -> None:
        """Restore :meth:`state` (or an older checkpoint's). Refuses a checkpoint whose ``model.*``
        config differs from this trainer's (one-line :class:`~imap.rl.checkpoint.CheckpointError`)."""
        check_same_network(ckpt["config"], to_container(self.cfg), where)
        load_state(self.modules, ckpt["modules"], where)
        self.optim.load_state_dict(ckpt["optim"])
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
        cfg, t = self.cfg, self.cfg.train
        n_envs, n_workers = int(cfg.env.num_envs), int(cfg.env.num_workers)
        per = n_envs // n_workers  # validated: a multiple (imap.config.validate)
        frames_per_batch = n_envs * int(t.steps_per_env)
        # a fresh seed per (run seed, batch): resumed runs do not replay the episodes already seen
        base_seed = int(cfg.seed) * 100_003 + self.batches * 1_009
        # each worker, and each kitchen in it, cycles through its own share of the scenes, so that
        # scene caches hold them all (a rebuild costs ~0.2 s); together they cover every scene
        from imap.sim.scenes import resolve_scenes

        names = resolve_scenes(to_container(cfg.env)["scenes"])
        shares = [names[w::n_workers] if len(names) >= n_envs else names for w in range(n_workers)]
        from imap.mapping import REWARD_ONLY  # workers map only what the reward reads (same voxel_gain)

        factories = [env_factory(cfg, num_envs=per, seed=base_seed + 7919 * i, env={"scenes": shares[i]},
                                 exclude=TRAINING_EXCLUDE, partition_scenes=True, mapper=REWARD_ONLY)
                     for i in range(n_workers)]
        if collector_backend(cfg) == "ray":
            # the same factories and policy as below, in Ray actors on any node; the learner stays here
            from imap.distributed import ImapRayCollector

            return ImapRayCollector(factories, self.modules.collect_policy, frames_per_batch=frames_per_batch,
                                    total_frames=total_frames, address=cfg.collector.address,
                                    cpus=float(cfg.collector.cpus_per_worker))
        if n_workers == 1:
            return Collector(factories[0], self.modules.collect_policy,
                             frames_per_batch=frames_per_batch, total_frames=total_frames)
        threads = self.threads
        # atomic: workers copy the weights on update_policy_weights_(), never read them mid-step
        with _workers_ignore_sigint():
            collector = MultiSyncCollector(factories, self.modules.collect_policy, frames_per_batch=frames_per_batch,
                                           total_frames=total_frames, cat_results="stack",
                                           weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
        # the collector lowers this process's torch threads to leave cores to its workers; in a
        # synchronous collector the workers are idle while we update, so take the cores back
        torch.set_num_threads(threads)
        return collector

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
        self.last_advantage = data.get("advantage").detach().clone()  # (N,) before the update: action_stats
        if LOGITS in data.keys() and keys.ACTION_MASK in data.keys():
            # how much of the unmasked policy lies on feasible actions (with masking: ρ before truncation)
            logs["feasible_mass"] = float(feasible_mass(data.get(LOGITS), data.get(keys.ACTION_MASK)).mean())
        gen = torch.Generator().manual_seed(int(self.cfg.seed) * 31 + self.batches)
        logs.update(ppo_update(self.loss, self.optim, self.modules.parameters(), data, epochs=int(t.epochs),
                               minibatch=int(t.minibatch), max_grad_norm=float(t.max_grad_norm), generator=gen))
        return logs

    def action_stats(self, batch: TensorDict) -> dict:
        """How the batch used the interaction actions: the share of steps that chose ``take``, that
        could have taken (the action mask), P(take | feasible), the same for ``put``; the mean
        advantage of taking against doing something else where taking was feasible; and the mean
        weighted reward terms per step (``alpha * new_interaction``, ``beta * new_cell``,
        ``voxel_gain * <voxel_key>``)."""
        names = self._actions
        a = batch.get(keys.ACTION).reshape(-1)
        out = {}
        nxt = batch.get("next")
        r = self.cfg.reward
        out["reward_int"] = float(r.alpha) * float(nxt.get(keys.NEW_INTERACTION).float().mean())
        out["reward_nav"] = float(r.beta) * float(nxt.get(keys.NEW_CELL).float().mean())
        voxel_key = str(r.get("voxel_key", keys.VOXEL_GAIN))
        if float(r.voxel_gain) > 0 and voxel_key in nxt.keys():
            out["reward_voxel"] = float(r.voxel_gain) * float(nxt.get(voxel_key).float().mean())
        if "take" not in names or keys.ACTION_MASK not in batch.keys():
            return out
        mask = batch.get(keys.ACTION_MASK).reshape(a.numel(), -1)
        adv = getattr(self, "last_advantage", None)  # of this batch, in the same (env, step) order
        adv = adv.reshape(-1) if adv is not None and adv.numel() == a.numel() else None
        for n in ("take", "put"):
            i = names.index(n)
            chosen, feas = a == i, mask[:, i]
            if n == "take":
                out["take_chosen"] = float(chosen.float().mean())
            out[f"{n}_feasible"] = float(feas.float().mean())
            if feas.any():
                out[f"{n}_chosen_if_feasible"] = float(chosen[feas].float().mean())
            if n == "take" and adv is not None:
                if (feas & chosen).any():
                    out["adv_take_if_feasible"] = float(adv[feas & chosen].mean())
                if (feas & ~chosen).any():
                    out["adv_other_if_take_feasible"] = float(adv[feas & ~chosen].mean())
        return out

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
    return MetricsLog(run.root, trainer.frames, resuming, row_at_checkpoint)


class _Progress:
    """The tqdm bar of a run: frames, fps, return, OC, PC, and one line when other processes share
    the cores (the update then uses fewer threads, see :mod:`imap.rl.cpu`)."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not enabled, dynamic_ncols=True)
        self.warned = False

    def show(self, n: int, row: dict, last: dict, load) -> None:
        self.bar.update(n)
        post = dict(fps=f"{row['fps']:.0f}", ret=f"{last['episode_return']:.2f}",
                    OC=f"{last['object_coverage']:.2f}", PC=f"{last['position_coverage']:.2f}")
        if load.oversubscribed:
            post["shared"] = f"{load.others:.1f}/{load.cpus} cores"
            if not self.warned:
                self.warned = True
                self.bar.write(f"imap-train: other processes use {load.others:.1f} of {load.cpus} cores: training "
                               f"is slower than on a quiet machine (update threads lowered to {row['threads']}; "
                               f"'threads' and 'cpu_others' in metrics.csv)")
        self.bar.set_postfix(**post)

    def close(self) -> None:
        self.bar.close()


def _shut_down_dead(collector) -> None:
    """Shut down a collector one of whose workers died, without waiting on it, and end the rest."""
    try:
        if _takes_timeout(collector.shutdown):
            collector.shutdown(timeout=10, raise_on_error=False)
        else:
            collector.shutdown()
    except Exception:
        pass
    _end_children()


def _train(cfg, run: RunPaths, resuming: bool, progress: bool, interrupted: list[int], at: dict) -> RunPaths:
    """The training loop: collect a batch, update, push the weights, log, evaluate, checkpoint."""
    trainer = Trainer(cfg, run)
    log = _start(trainer, run, resuming)
    checkpoint_frames = trainer.frames if resuming else None
    at.update(frames=trainer.frames, checkpoint=checkpoint_frames)
    total, every = int(cfg.train.frames), int(cfg.train.eval_every)  # eval_every 0: only at the end
    if total <= trainer.frames:
        log.close()
        print(f"nothing to do: {trainer.frames} of {total} frames done in {run.root}")
        return run
    collector, bar, stop = None, None, None
    in_collector = True  # an error now comes from the collector (its workers), not the learner
    try:
        collector = trainer.make_collector(total - trainer.frames)
        in_collector = False
        bar = _Progress(total, trainer.frames, progress)
        next_eval = (trainer.frames // every + 1) * every if every > 0 else math.inf
        monitor, time_before = CpuMonitor(), trainer.time_s
        t_start = t_prev = time.perf_counter()
        in_collector = True
        for batch in collector:
            in_collector = False
            t_collected = time.perf_counter()
            lr = trainer.set_learning_rate()
            # an update's threads on cores that other processes also use wait for each other at every
            # barrier: use only the cores others left free during the collection (imap.rl.cpu)
            load = monitor.sample()
            torch.set_num_threads(monitor.threads(trainer.threads, load))
            stats = trainer.update(batch)
            stats.update(trainer.action_stats(batch), threads=torch.get_num_threads(), cpu_others=round(load.others, 2))
            torch.set_num_threads(trainer.threads)
            t_updated, n = time.perf_counter(), batch.numel()
            trainer.frames, trainer.batches = trainer.frames + n, trainer.batches + 1
            trainer.time_s = time_before + (t_updated - t_start)
            at["frames"] = trainer.frames
            in_collector = True
            collector.update_policy_weights_()
            in_collector = False
            ep = trainer.episode_stats(batch)
            trainer.last.update({k: ep[k] for k in trainer.last if k in ep})
            row = {"frames": trainer.frames, "batch": trainer.batches, "time_s": round(trainer.time_s, 2),
                   "fps": n / (t_updated - t_prev), "collect_fps": n / max(t_collected - t_prev, 1e-9),
                   "update_fps": n / max(t_updated - t_collected, 1e-9), "lr": lr,
                   "episodes": ep["episodes"], **trainer.last, **stats}
            improved = False
            if trainer.frames >= min(next_eval, total):
                row.update(ev := trainer.evaluate())
                next_eval += every if every > 0 else 0
                if improved := ev["eval_return"] > trainer.best_eval:
                    trainer.best_eval = ev["eval_return"]
            # the checkpoint carries its row: a kill between the two loses neither (see _restore_metrics);
            # best.pt is always a copy of a latest.pt, so it is a state the run really passed through
            if improved or trainer.batches % int(cfg.train.checkpoint_every) == 0 or trainer.frames >= total:
                state = trainer.state(row)
                save_checkpoint(state, run.latest, keep_previous=True)
                at["checkpoint"] = checkpoint_frames = trainer.frames
                if improved:
                    save_checkpoint(state, run.best)
            log.write(row, trainer.frames)
            bar.show(n, row, trainer.last, load)
            t_prev = time.perf_counter()
            if trainer.frames >= total:
                break
            in_collector = True
    except BaseException as err:
        if interrupted:
            stop = TrainingInterrupted(run.root, trainer.frames, checkpoint_frames, interrupted[0])
        elif in_collector and isinstance(err, Exception) and (detail := _worker_death(err, collector)) is not None:
            stop = WorkerDied(run.root, trainer.frames, checkpoint_frames, detail)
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
