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

import csv
import io
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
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
from imap.config import ConfigError, to_container, validate
from imap.factory import TRAINING_EXCLUDE, build_env, env_factory, world_options
from imap.keys import EMBEDDING, HIDDEN, LOGITS, STATE_VALUE as VALUE_KEY
from imap.models.policy import PolicyModules  # noqa: F401 (annotations)
from imap.rl.checkpoint import (CheckpointError, check_same_network, config_changes, load_checkpoint, load_state,
                                 previous_path, rng_state, save_checkpoint, set_rng_state)
from imap.rl.cpu import CpuMonitor, available_cpus
from imap.rl.modules import build_modules, obs_shape as _obs_shape  # noqa: F401 (re-exported)
from imap.rl.ppo import ppo_update
from imap.rl.vtrace import feasible_mass, log_importance_ratio, vtrace_targets

METRIC_FIELDS = ["frames", "batch", "time_s", "fps", "collect_fps", "update_fps", "loss_objective", "loss_critic",
                 "loss_entropy", "entropy", "kl_approx", "clip_fraction", "explained_variance", "lr",
                 "episode_return", "object_coverage", "position_coverage", "episodes",
                 "eval_return", "eval_object_coverage", "eval_position_coverage", "feasible_mass",
                 # what the policy does with interaction (see Trainer.action_stats) and the two reward terms
                 "take_chosen", "take_feasible", "take_chosen_if_feasible", "put_feasible", "put_chosen_if_feasible",
                 "adv_take_if_feasible", "adv_other_if_take_feasible", "reward_int", "reward_nav",
                 # the machine: torch threads of the update and CPU cores other processes used meanwhile
                 "threads", "cpu_others"]
MASK_CORRECTIONS = ("none", "vtrace")
COLLECTOR_BACKENDS = ("local", "ray")


FORMAT = "imap-train/2"
"""Training checkpoint format: tensors and plain data only (loads with ``weights_only=True``)."""

atomic_save = save_checkpoint  # the name this module used before imap.rl.checkpoint existed


class RunDirError(RuntimeError):
    """The run directory cannot be used: in use by another process, or not creatable/writable."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM stopped a run; the last checkpoint is intact.

    Attributes:
        run: the run directory. frames: frames trained when it stopped. checkpoint_frames: frames of
        the last checkpoint (``None``: none was written). removed: the run had no checkpoint yet and
        its directory was removed. signum: the signal.
    """

    def __init__(self, run: Path, frames: int, checkpoint_frames: int | None, signum: int):
        super().__init__(f"interrupted at {frames} frames")
        self.run, self.frames, self.checkpoint_frames, self.signum = run, frames, checkpoint_frames, signum
        self.removed = False


class WorkerDied(RuntimeError):
    """A collector worker (a process, or a Ray actor) died mid-run — a crash, the OOM killer, a kill —
    so the collector cannot go on; the last checkpoint is intact and the run resumes from it.

    Attributes: run, frames, checkpoint_frames (``None``: none yet), detail (what the collector said),
    removed (the run had no checkpoint and its directory was removed)."""

    def __init__(self, run: Path, frames: int, checkpoint_frames: int | None, detail: str):
        super().__init__(f"a collector worker died at {frames} frames ({detail})")
        self.run, self.frames, self.checkpoint_frames, self.detail = run, frames, checkpoint_frames, detail
        self.removed = False


_DEATHS = ("ActorDiedError", "RayActorError", "WorkerCrashedError", "ActorUnavailableError", "OwnerDiedError")


def _dead_workers(collector) -> str | None:
    """``worker 1 ended by SIGKILL`` for the worker processes of ``collector`` that are gone."""
    import signal as _signal

    dead = []
    for i, proc in enumerate(getattr(collector, "procs", None) or []):
        try:
            code = proc.exitcode
        except ValueError:  # closed by TorchRL's own check: it was found dead
            dead.append(f"worker {i} ended")
            continue
        if code is not None:
            how = (f"by {_signal.Signals(-code).name}" if code < 0 and -code in _signal.valid_signals()
                   else f"with exit code {code}")
            dead.append(f"worker {i} ended {how}")
    # TorchRL terminates the other workers once it sees one dead: name the cause, not those SIGTERMs
    cause = [d for d in dead if not d.endswith("by SIGTERM")]
    return ", ".join(cause or dead) or None


def _worker_death(err: BaseException, collector=None) -> str | None:
    """A short description when ``err`` (raised by a collector call) means a worker died, else ``None``."""
    if collector is not None and (dead := _dead_workers(collector)):
        return dead
    # an error raised "from None" has said why in its own words (imap.distributed.explain: a node
    # without Vulkan): the Ray death it hides is its consequence, not the cause to report
    context = None if err.__suppress_context__ else err.__context__
    for e in (err, err.__cause__, context):
        if e is None:
            continue
        text = str(e).strip()
        name, msg = type(e).__name__, (text.splitlines()[0].split(". ")[0] if text else "")
        if name in _DEATHS:
            return f"{name}: {msg}" if msg else name
        if isinstance(e, (EOFError, BrokenPipeError, ConnectionResetError)):
            return f"{name}: the pipe to a worker closed"
        low = msg.lower()
        if isinstance(e, RuntimeError) and "worker" in low and any(w in low for w in ("fail", "crash", "died", "dead")):
            return msg
    return None


def _takes_timeout(fn) -> bool:
    import inspect

    try:
        return "timeout" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def _end_children() -> None:
    """Terminate this process's remaining worker processes (a collector whose worker died leaves
    the others waiting, and the interpreter would wait for them at exit)."""
    import multiprocessing as mp

    for child in mp.active_children():
        child.terminate()
    for child in mp.active_children():
        child.join(timeout=5)
        if child.is_alive():
            child.kill()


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
    def previous(self) -> Path:
        return previous_path(self.latest)

    @property
    def best(self) -> Path:
        return self.root / "checkpoints" / "best.pt"

    @property
    def lock(self) -> Path:
        return self.root / "train.lock"

    @property
    def resumes(self) -> Path:
        return self.root / "resumes.jsonl"


class RunLock:
    """An exclusive ``flock`` on ``<run>/train.lock``, held while a process trains in the run.

    The kernel drops the lock when the process ends, however it ends (``kill -9`` included), so a
    stale lock never blocks a resume; the file keeps the holder's PID for the error message.
    (``flock`` is per machine: two hosts sharing a run directory over NFS are not excluded.)

    Raises:
        RunDirError: another process holds the lock (naming its PID), or the file cannot be made.
    """

    def __init__(self, root: Path):
        import fcntl

        self.path = Path(root) / "train.lock"
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise RunDirError(f"cannot use run directory {root}: cannot create {self.path.name} "
                              f"({err.strerror}); the run directory must be writable") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.pread(self.fd, 512, 0).decode(errors="replace").split()
            os.close(self.fd)
            pid = other[0] if other else "unknown"
            raise RunDirError(f"run directory {root} is in use by another imap-train (pid {pid}); wait for it to "
                              f"finish or stop it (kill {pid}) before resuming it") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()} {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(sys.argv)}\n".encode(), 0)

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the last descriptor releases the flock
            self.fd = None


def new_run_dir(cfg) -> RunPaths:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(cfg.run_dir) / f"{cfg.name}__{cfg.seed}__{stamp}"
    k = 1
    while True:
        try:
            root.mkdir(parents=True)
            return RunPaths(root)
        except FileExistsError:  # another run started in the same second
            k += 1
            root = Path(cfg.run_dir) / f"{cfg.name}__{cfg.seed}__{stamp}-{k}"
        except OSError as err:
            raise RunDirError(f"cannot create run directory {root}: {err.strerror}; set run_dir= to a writable "
                              "directory") from None


def _atomic_text(path: Path, text: str) -> None:
    """Write a small text file by rename, so a kill leaves the old or the new file, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


COMMANDS_FILE = "commands.jsonl"  # one line per start and resume of a run: the command line


def _save_config(run: RunPaths, cfg) -> None:
    c = to_container(cfg)
    c["resume"] = None  # the config describes the run; resuming it is a command, not part of it
    _atomic_text(run.config, OmegaConf.to_yaml(OmegaConf.create(c)))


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
        weighted reward terms per step (``alpha * new_interaction``, ``beta * new_cell``)."""
        names = self._actions
        a = batch.get(keys.ACTION).reshape(-1)
        out = {}
        nxt = batch.get("next")
        r = self.cfg.reward
        out["reward_int"] = float(r.alpha) * float(nxt.get(keys.NEW_INTERACTION).float().mean())
        out["reward_nav"] = float(r.beta) * float(nxt.get(keys.NEW_CELL).float().mean())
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


# --------------------------------------------------------------------------- signals
@contextmanager
def _workers_ignore_sigint():
    """Spawned collector workers inherit an ignored SIGINT (Python keeps it ignored): Ctrl-C reaches
    the main process only, which shuts the workers down, instead of a traceback from each worker.
    (A Ctrl-C during the few seconds the workers start is ignored with them.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise ``KeyboardInterrupt`` once and are noted in the yielded list (the
    exception may surface wrapped in another one, e.g. from inside TensorDict); repeats are ignored
    while the run shuts down."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def handler(signum, frame):
        if got:
            return
        got.append(signum)
        raise KeyboardInterrupt

    # a signal the parent process ignores stays ignored (e.g. SIGINT of a background job `imap-train ... &`)
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield got
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# --------------------------------------------------------------------------- metrics
def _read_rows(path: Path) -> list[dict]:
    """The complete rows of ``metrics.csv``: a line cut short by a kill is dropped — the last line when
    the file does not end in a newline (cut inside a field, however many fields it has), and any line
    with too few or too many fields or no frame count."""
    if not path.exists():
        return []
    text = path.read_text(errors="replace")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # every row is written whole, newline last
    rows = []
    with io.StringIO(text, newline="") as f:
        for r in csv.DictReader(f):
            try:
                int(r["frames"])
            except (KeyError, TypeError, ValueError):
                continue
            if None in r.values() or None in r:  # too few or too many fields
                continue
            rows.append(r)
    return rows


def _csv_row(row: dict) -> dict:
    return {k: row.get(k, "") for k in METRIC_FIELDS}


def _restore_metrics(path: Path, frames: int, ckpt_row: dict | None) -> dict | None:
    """Make ``metrics.csv`` end at the checkpoint of ``frames``: drop later rows, add the checkpoint's
    own row if a kill lost it; returns that row (for TensorBoard), ``None`` if neither has it."""
    rows = [r for r in _read_rows(path) if int(r["frames"]) <= frames]
    have = next((r for r in rows if int(r["frames"]) == frames), None)
    if have is None and ckpt_row is not None:
        rows.append(_csv_row(ckpt_row))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    _atomic_text(path, buf.getvalue())
    if ckpt_row is not None:
        return dict(ckpt_row)
    return dict(have) if have is not None else None


def _tb_row(writer, row: dict, step: int) -> None:
    for k, v in row.items():
        if k in ("frames", "batch"):
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(x):
            writer.add_scalar(k, x, step)


# --------------------------------------------------------------------------- resume
def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr, flush=True)


def load_latest(run: RunPaths) -> tuple[dict, Path]:
    """The newest readable checkpoint of ``run``: ``latest.pt``, else (with a one-line warning)
    ``latest.prev.pt``.

    Raises:
        FileNotFoundError: neither exists. CheckpointError: neither is readable.
    """
    existing = [p for p in (run.latest, run.previous) if p.exists()]
    if not existing:
        raise FileNotFoundError(f"cannot resume: no checkpoint at {run.latest}")
    problems = [] if run.latest.exists() else [f"{run.latest} is missing"]
    for path in existing:
        try:
            ckpt = load_checkpoint(path, policy=True)
        except CheckpointError as err:
            problems.append(str(err))
            continue
        if problems:
            _warn(f"{problems[0]}; resuming from {path.name} ({int(ckpt['frames'])} frames) instead")
        return ckpt, path
    raise CheckpointError(f"cannot resume {run.root}: " + "; ".join(problems))


def resume_config(run_dir: str | Path, overrides=(), schema: str | Path | None = None):
    """The saved config of ``run_dir`` with ``overrides`` applied (``resume=`` itself dropped),
    checked (:func:`imap.config.validate`). Without ``config.yaml`` the config stored in the
    checkpoint is used (with a warning); :func:`train` writes ``config.yaml`` again."""
    from imap.config import load_config

    run = RunPaths(Path(run_dir))
    if not run.root.is_dir():
        raise FileNotFoundError(f"cannot resume: no checkpoint at {run.latest} (no such run directory)")
    overrides = [o for o in overrides if not o.startswith("resume=")] + [f"resume={run_dir}"]
    saved, why = None, "is missing"
    if run.config.is_file():
        try:
            saved = OmegaConf.to_container(OmegaConf.load(run.config))
            why = None if isinstance(saved, dict) and saved else "is empty or not a mapping"
        except Exception as err:  # a cut or hand-broken YAML file: OmegaConf/yaml raise many kinds
            why = f"cannot be read ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})"
    if why is not None:  # the checkpoint holds the config the run saved with it: the better copy
        ckpt, used = load_latest(run)
        _warn(f"{run.config} {why}; using the config saved in {used}")
        saved = dict(ckpt["config"])
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "config.yaml"
        OmegaConf.save(OmegaConf.create(migrate_config(saved)), path)
        try:
            return load_config(path, overrides, schema=schema)
        except ValueError as err:  # name the run's file, not the temporary copy
            raise ValueError(str(err).replace(str(path), f"{run.config} (resume={run_dir})")) from None


def migrate_config(saved: dict) -> dict:
    """A run's saved config in today's schema, meaning what it meant when the run started: env
    options it predates get their old values (:data:`imap.sim.world.LEGACY_OPTIONS`), and the
    mapper's options, once beside ``mapping.enabled``, move to ``mapping.mapper``."""
    from imap.factory import mapping_options
    from imap.sim.world import LEGACY_OPTIONS

    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in saved.items()}
    cfg["env"] = {**LEGACY_OPTIONS, **(cfg.get("env") or {})}
    if "model" in cfg:
        from imap.rl.checkpoint import LEGACY_MODEL

        cfg["model"] = {**LEGACY_MODEL, **(cfg.get("model") or {})}
    if "mapping" in cfg:
        cfg["mapping"] = mapping_options(cfg["mapping"])
    return cfg


def _record_command(run: RunPaths, command: list[str]) -> None:
    """One line in ``commands.jsonl``: when, which process, the command line (its overrides included)."""
    entry = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "pid": os.getpid(), "command": [str(c) for c in command]}
    with open(run.root / COMMANDS_FILE, "a") as f:
        f.write(json.dumps(entry) + "\n")


def _record_resume(run: RunPaths, saved: dict, cfg, frames: int, used: Path) -> None:
    """Write the config now in effect to ``config.yaml`` and one line about this resume to ``resumes.jsonl``."""
    changes = config_changes(saved, to_container(cfg))
    _save_config(run, cfg)
    entry = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "pid": os.getpid(), "frames": frames,
             "checkpoint": str(used.relative_to(run.root)), "changed": {k: list(v) for k, v in changes.items()}}
    with open(run.resumes, "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())
    what = "; changed: " + ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items()) if changes else ""
    print(f"resuming {run.root} at {frames} frames from {entry['checkpoint']}{what}", flush=True)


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


def _check_writable(root: Path) -> None:
    try:
        with tempfile.TemporaryFile(dir=root):
            pass
    except OSError as err:
        raise RunDirError(f"cannot use run directory {root}: it is not writable ({err.strerror})") from None


def _train(cfg, run: RunPaths, resuming: bool, progress: bool, interrupted: list[int], at: dict) -> RunPaths:
    trainer = Trainer(cfg, run)
    row_at_checkpoint = None
    checkpoint_frames = None
    if resuming:
        ckpt, used = load_latest(run)
        trainer.load(ckpt, used)
        checkpoint_frames = trainer.frames
        at.update(frames=trainer.frames, checkpoint=checkpoint_frames)
        row_at_checkpoint = _restore_metrics(run.metrics, trainer.frames, ckpt.get("row"))
        if "time_s" not in ckpt and row_at_checkpoint is not None:  # an older checkpoint: its row has it
            trainer.time_s = float(row_at_checkpoint.get("time_s") or 0.0)
        _record_resume(run, ckpt["config"], cfg, trainer.frames, used)
    else:
        _save_config(run, cfg)
    from torch.utils.tensorboard import SummaryWriter

    # purge from the checkpoint's step on (points of redone batches, and of the checkpoint's own
    # batch, which may or may not have been written before a kill), then give that row again
    writer = SummaryWriter(str(run.tb), purge_step=trainer.frames if resuming else None)
    if row_at_checkpoint is not None:
        _tb_row(writer, row_at_checkpoint, trainer.frames)
    writer.flush()
    new_file = not run.metrics.exists()
    csv_f = open(run.metrics, "a", newline="")
    csv_w = csv.DictWriter(csv_f, fieldnames=METRIC_FIELDS)
    if new_file:
        csv_w.writeheader()
        csv_f.flush()
    total = int(cfg.train.frames)
    if total - trainer.frames <= 0:
        csv_f.close()
        writer.close()
        print(f"nothing to do: {trainer.frames} of {total} frames done in {run.root}")
        return run
    collector, bar, stop = None, None, None
    in_collector = [True]  # an error now comes from the collector (its workers), not the learner
    try:
        collector = trainer.make_collector(total - trainer.frames)
        in_collector[0] = False
        bar = tqdm(total=total, initial=trainer.frames, unit="frame", disable=not progress, dynamic_ncols=True)
        every = int(cfg.train.eval_every)  # 0: only the final evaluation
        next_eval = (trainer.frames // every + 1) * every if every > 0 else float("inf")
        t_start, t_prev = time.perf_counter(), time.perf_counter()
        time_before = trainer.time_s
        monitor, shared_warned = CpuMonitor(), False
        in_collector[0] = True
        for batch in collector:
            in_collector[0] = False
            t_collected = time.perf_counter()
            lr = trainer.set_learning_rate()
            # an update's threads on cores that other processes also use wait for each other at every
            # barrier: use only the cores others left free during the collection (imap.rl.cpu)
            load = monitor.sample()
            torch.set_num_threads(monitor.threads(trainer.threads, load))
            stats = trainer.update(batch)
            stats.update(trainer.action_stats(batch), threads=torch.get_num_threads(), cpu_others=round(load.others, 2))
            torch.set_num_threads(trainer.threads)
            t_updated = time.perf_counter()
            n = batch.numel()
            trainer.frames += n
            trainer.batches += 1
            trainer.time_s = time_before + (t_updated - t_start)
            at["frames"] = trainer.frames
            in_collector[0] = True
            collector.update_policy_weights_()
            in_collector[0] = False
            ep = trainer.episode_stats(batch)
            for k in ("episode_return", "object_coverage", "position_coverage"):
                if k in ep:
                    trainer.last[k] = ep[k]
            row = {"frames": trainer.frames, "batch": trainer.batches, "time_s": round(trainer.time_s, 2),
                   "fps": n / (t_updated - t_prev), "collect_fps": n / max(t_collected - t_prev, 1e-9),
                   "update_fps": n / max(t_updated - t_collected, 1e-9), "lr": lr,
                   "episodes": ep["episodes"], **trainer.last, **stats}
            improved = False
            if trainer.frames >= next_eval or trainer.frames >= total:
                ev = trainer.evaluate()
                row.update(ev)
                next_eval += every if every > 0 else 0
                if ev["eval_return"] > trainer.best_eval:
                    trainer.best_eval = ev["eval_return"]
                    improved = True
            # the checkpoint carries its row: a kill between the two loses neither (see _restore_metrics);
            # best.pt is always a copy of a latest.pt, so it is a state the run really passed through
            if improved or trainer.batches % int(cfg.train.checkpoint_every) == 0 or trainer.frames >= total:
                state = trainer.state(row)
                save_checkpoint(state, run.latest, keep_previous=True)
                checkpoint_frames = trainer.frames
                at["checkpoint"] = checkpoint_frames
                if improved:
                    save_checkpoint(state, run.best)
            csv_w.writerow(_csv_row(row))
            csv_f.flush()
            os.fsync(csv_f.fileno())
            _tb_row(writer, row, trainer.frames)
            writer.flush()  # a kill -9 loses no TensorBoard point that metrics.csv has
            bar.update(n)
            post = dict(fps=f"{row['fps']:.0f}", ret=f"{trainer.last['episode_return']:.2f}",
                        OC=f"{trainer.last['object_coverage']:.2f}", PC=f"{trainer.last['position_coverage']:.2f}")
            if load.oversubscribed:
                post["shared"] = f"{load.others:.1f}/{load.cpus} cores"
                if not shared_warned:
                    shared_warned = True
                    bar.write(f"imap-train: other processes use {load.others:.1f} of {load.cpus} cores: training "
                              f"is slower than on a quiet machine (update threads lowered to "
                              f"{stats['threads']}; 'threads' and 'cpu_others' in metrics.csv)")
            bar.set_postfix(**post)
            t_prev = time.perf_counter()
            if trainer.frames >= total:
                break
            in_collector[0] = True
    except BaseException as err:
        if interrupted:
            stop = TrainingInterrupted(run.root, trainer.frames, checkpoint_frames, interrupted[0])
        elif in_collector[0] and isinstance(err, Exception) and (detail := _worker_death(err, collector)) is not None:
            stop = WorkerDied(run.root, trainer.frames, checkpoint_frames, detail)
            try:
                if collector is not None:
                    if _takes_timeout(collector.shutdown):
                        collector.shutdown(timeout=10, raise_on_error=False)
                    else:
                        collector.shutdown()
            except Exception:
                pass
            collector = None
            _end_children()
        else:
            raise
    finally:
        for close in (lambda: bar is not None and bar.close(), lambda: collector is not None and collector.shutdown(),
                      csv_f.close, writer.close):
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
