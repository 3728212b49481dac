"""A training run's directory: its paths, the lock that keeps a second process out, the config and
command records, and where a resume starts from (the newest readable checkpoint, the saved config
in today's schema).

Layout: ``config.yaml`` (the config in effect), ``commands.jsonl`` (one line per start and resume),
``resumes.jsonl`` (what each resume changed), ``metrics.csv`` and ``tb/`` (:mod:`imap.rl.metrics_log`),
``checkpoints/latest.pt`` with ``latest.prev.pt`` and ``best.pt`` (:mod:`imap.rl.checkpoint`), and
``train.lock``. See ``docs/run_safety.md``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from imap.config import to_container
from imap.rl.migrate import migrate
from imap.rl.checkpoint import CheckpointError, config_changes, load_checkpoint, previous_path


class RunDirError(RuntimeError):
    """The run directory cannot be used: in use by another process, or not creatable/writable."""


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

def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr, flush=True)


def load_latest(run: RunPaths, policy: bool = True) -> tuple[dict, Path]:
    """The newest readable checkpoint of ``run``: ``latest.pt``, else (with a one-line warning)
    ``latest.prev.pt``; ``policy``: it must be an imap policy checkpoint (``False``: any, e.g. ScanBot's).

    Raises:
        FileNotFoundError: neither exists. CheckpointError: neither is readable.
    """
    existing = [p for p in (run.latest, run.previous) if p.exists()]
    if not existing:
        raise FileNotFoundError(f"cannot resume: no checkpoint at {run.latest}")
    problems = [] if run.latest.exists() else [f"{run.latest} is missing"]
    for path in existing:
        try:
            ckpt = load_checkpoint(path, policy=policy)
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
        OmegaConf.save(OmegaConf.create(migrate(saved)), path)
        try:
            return load_config(path, overrides, schema=schema)
        except ValueError as err:  # name the run's file, not the temporary copy
            raise ValueError(str(err).replace(str(path), f"{run.config} (resume={run_dir})")) from None


def _record_command(run: RunPaths, command: list[str]) -> None:
    """One line in ``commands.jsonl``: when, which process, the command line (its overrides included)."""
    entry = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "pid": os.getpid(), "command": [str(c) for c in command]}
    with open(run.root / COMMANDS_FILE, "a") as f:
        f.write(json.dumps(entry) + "\n")


def _record_resume(run: RunPaths, saved: dict, cfg, frames: int, used: Path) -> None:
    """Write the config now in effect to ``config.yaml`` and one line about this resume to ``resumes.jsonl``."""
    changes = config_changes(migrate(saved), to_container(cfg))  # not the keys added since, at their old values
    _save_config(run, cfg)
    entry = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "pid": os.getpid(), "frames": frames,
             "checkpoint": str(used.relative_to(run.root)), "changed": {k: list(v) for k, v in changes.items()}}
    with open(run.resumes, "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())
    what = "; changed: " + ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items()) if changes else ""
    print(f"resuming {run.root} at {frames} frames from {entry['checkpoint']}{what}", flush=True)

def _check_writable(root: Path) -> None:
    try:
        with tempfile.TemporaryFile(dir=root):
            pass
    except OSError as err:
        raise RunDirError(f"cannot use run directory {root}: it is not writable ({err.strerror})") from None
