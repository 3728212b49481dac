"""``imap-train CONFIG [key=value ...]``: train the interactive exploration policy with PPO.

Overrides use Hydra's grammar: ``key=value``, ``group=option`` (``reward=nav``, ``loss=vtrace``),
``+group=option`` for a group the config does not list (``+collector=ray``), ``++key=value``,
``~key`` (back to the schema's default, :mod:`imap.schema`), ``key=[a,b]`` for a list. ``-m``/``--multirun`` runs a
sweep through Hydra's launcher — the basic one, the runs one after another, unless
``hydra/launcher=submitit_slurm`` (the ``dist`` extra) sends them to Slurm — over every
combination of the comma-separated values, for each CONFIG given; every run gets its own run
directory, and Hydra's sweep record goes to ``<run_dir>/multirun/<name>__<time>/``
(``<job>/run_dir.txt`` names each job's run directory).

Examples:
    imap-train conf/interact_nav.yaml
    imap-train conf/nav.yaml train.frames=200000 env.num_envs=4
    imap-train conf/interact_nav.yaml resume=runs/interact_nav__0__20261213-120000
    imap-train conf/interact_nav.yaml --rollout      # a short random rollout that writes images
    imap-train conf/interact_nav.yaml reward=interact +collector=ray
    imap-train -m conf/nav.yaml conf/interact.yaml seed=0,1,2 train.frames=200000   # 6 runs
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
import time
from pathlib import Path

from imap.config import ConfigError, load_config, validate
from imap.sim.render import RenderDeviceError


def _fails() -> tuple:
    """The errors that end ``imap-train`` with one line (not a traceback). Light on purpose: a config
    error is refused before torch is imported (~1 s, not ~8), so the trainer's modules are not imported
    to name their errors — a RunDirError can only come from imap.rl.rundir once it is imported, and a
    CheckpointError is a ValueError."""
    from imap.rl.stops import WorkerDied

    rundir = sys.modules.get("imap.rl.rundir")
    return (ValueError, FileNotFoundError, ConfigError, RenderDeviceError, OSError, WorkerDied,
            *((rundir.RunDirError,) if rundir is not None else ()))


def _exit(err: BaseException, config) -> None:
    """``sys.exit`` with the one line for ``err`` (an interrupt: what was kept and how to resume)."""
    from imap.rl.stops import TrainingInterrupted, WorkerDied

    if isinstance(err, WorkerDied):
        if err.removed or err.checkpoint_frames is None:
            kept = f"before the first checkpoint: nothing to resume (removed {err.run})"
        else:
            kept = (f"the checkpoint at {err.checkpoint_frames} frames is intact. Resume with: "
                    f"imap-train {shlex.quote(str(config))} resume={shlex.quote(str(err.run))}")
        sys.exit(f"imap-train: a collector worker died at {err.frames} frames ({err.detail}); {kept}")
    if isinstance(err, TrainingInterrupted):
        if err.removed or err.checkpoint_frames is None:
            msg = (f"interrupted at {err.frames} frames, before the first checkpoint: nothing to resume "
                   f"(removed {err.run})")
        else:
            msg = (f"interrupted at {err.frames} frames; the checkpoint at {err.checkpoint_frames} frames is intact. "
                   f"Resume with: imap-train {shlex.quote(str(config))} resume={shlex.quote(str(err.run))}")
        print(f"imap-train: {msg}", file=sys.stderr, flush=True)
        sys.exit(128 + err.signum)
    sys.exit(f"imap-train: {err}")


def _is_config(item: str) -> bool:
    return item.endswith(".yaml") and "=" not in item and not item.startswith(("~", "+"))


def _is_resume(cfg) -> bool:
    return cfg.resume is not None and str(cfg.resume).strip() != ""


def run_one(config: str | Path, overrides: list[str], rollout: bool = False, progress: bool = True) -> Path:
    """One run of ``config`` with ``overrides`` (a training, or a rollout); returns its directory."""
    # a resume's command line is checked once merged with the run's own config (resume_config)
    cfg = load_config(config, overrides, check=False)
    if not _is_resume(cfg):
        validate(cfg)
    if rollout:
        from imap.cli.rollout import rollout as random_rollout

        out = Path(cfg.run_dir) / f"{cfg.name}__rollout"
        out.mkdir(parents=True, exist_ok=True)
        print(f"wrote {random_rollout(cfg, out)}")
        return out
    from imap.rl.trainer import resume_config, train

    if _is_resume(cfg):  # the run's saved config wins; explicit overrides (e.g. train.frames) still apply
        from imap.conf_compose import config_home, group_overrides_as_keys

        # the saved config has no defaults list: a group of the command line (the same command that
        # started the run, +model=gru) arrives as the keys it sets; conf/clutter/*.yaml: the schema
        # is conf/base.yaml's
        keyed = group_overrides_as_keys(config, overrides)
        cfg = resume_config(cfg.resume, keyed, schema=config_home(Path(config))[0] / "base.yaml")
    command = ["imap-train", str(config), *overrides]
    return train(cfg, resume=cfg.resume, progress=progress, command=command).root


def _check_sweep(configs: list[str], overrides: list[str]) -> dict[str, list[list[str]]]:
    """Every job of the sweep, composed and checked before the first one starts: a bad value in the
    last combination must not fail hours into a sweep."""
    from imap.conf_compose import ComposeError, sweep_jobs
    from imap.rl.trainer import preflight

    jobs = {}
    for config in configs:
        try:
            jobs[config] = sweep_jobs(config, overrides)
        except ComposeError as err:
            raise ConfigError(str(err)) from None
        for job in jobs[config]:
            cfg = load_config(config, job, check=False)
            if not _is_resume(cfg):
                preflight(cfg)  # validation, loss and collector sections, env options, scenes
            elif not (Path(cfg.resume) / "config.yaml").exists():
                raise FileNotFoundError(f"cannot resume: no run at {cfg.resume} (job {' '.join(job)})")
    return jobs


def multirun(configs: list[str], overrides: list[str], rollout: bool = False, progress: bool = True) -> list[Path]:
    """A Hydra multirun of ``overrides`` over each of ``configs``; returns the sweep directories."""
    from imap.conf_compose import multirun as hydra_multirun

    jobs = _check_sweep(configs, overrides)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    sweeps = []
    for config in configs:
        first = load_config(config, jobs[config][0], check=False)
        print(f"{config}: {len(jobs[config])} runs", flush=True)

        def task(job_overrides: list[str], config=config) -> str:
            from hydra.core.hydra_config import HydraConfig

            hc = HydraConfig.get()
            out = Path(hc.runtime.output_dir)
            with _tee(out / f"{hc.job.name}.log"):  # the job's log (Hydra's file): what the job printed
                try:
                    root = run_one(config, job_overrides, rollout=rollout, progress=progress)
                except BaseException as err:  # SystemExit passes through Hydra: the sweep stops with one line
                    from imap.rl.stops import TrainingInterrupted

                    if isinstance(err, (TrainingInterrupted, *_fails())):
                        _exit(err, config)
                    raise
            (out / "run_dir.txt").write_text(f"{Path(root).resolve()}\n")
            return str(root)

        sweep_dir = Path(first.run_dir) / "multirun" / f"{first.name}__{stamp}"
        _check_writable_dir(Path(first.run_dir), "run_dir")  # before Hydra makes the sweep directory
        sweeps.append(hydra_multirun(config, overrides, task, sweep_dir=sweep_dir, prog="imap-train"))
    return sweeps


class _Tee:
    """A text stream that writes to ``stream`` and to ``log`` (progress-bar redraws, ``\r``, only to ``stream``)."""

    def __init__(self, stream, log):
        self._stream, self._log = stream, log

    def write(self, text: str) -> int:
        self._stream.write(text)
        if "\r" not in text:
            self._log.write(text)
        return len(text)

    def flush(self) -> None:
        self._stream.flush()
        self._log.flush()

    def __getattr__(self, name):  # isatty, fileno, encoding, ...: the real stream's
        return getattr(self._stream, name)


@contextlib.contextmanager
def _tee(path: Path):
    """Copy stdout and stderr into ``path`` (appended) while the block runs, and the one-line error a
    job ends with; Hydra's own job log is that file, which imap's prints (not ``logging``) left empty."""
    with open(path, "a", buffering=1) as log:
        saved = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = _Tee(saved[0], log), _Tee(saved[1], log)
        try:
            yield
        except SystemExit as err:
            if isinstance(err.code, str):
                log.write(err.code + "\n")
            raise
        finally:
            sys.stdout, sys.stderr = saved


def _check_writable_dir(d: Path, name: str) -> None:
    """``d`` is (or can become) a directory: no file in its place or above it; one line otherwise."""
    from imap.config import ConfigError

    for p in [d, *d.parents]:
        if p.exists():
            if not p.is_dir():
                raise ConfigError(f"{name}={d}: {p} is a file, not a directory; set {name}= to a writable directory")
            if not os.access(p, os.W_OK):
                raise ConfigError(f"{name}={d}: {p} is not writable; set {name}= to a writable directory")
            return


def main(argv=None) -> None:
    from imap import faults
    from imap import signals

    saved = signals.install()  # outside the trainer's own handlers (start-up, config): one line, 130/143
    p = argparse.ArgumentParser(prog="imap-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("items", nargs="+", metavar="CONFIG [override ...]",
                   help="a YAML config (several with -m), e.g. conf/interact_nav.yaml, then Hydra overrides, "
                        "e.g. train.frames=200000 env.num_envs=4")
    p.add_argument("-m", "--multirun", action="store_true",
                   help="a sweep: one run per combination of comma-separated values (seed=0,1,2), per CONFIG")
    p.add_argument("--rollout", action="store_true", help="only run a short random-policy rollout that writes images")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_intermixed_args(argv)  # flags may stand between the config and its overrides
    configs = [i for i in args.items if _is_config(i)]
    overrides = [i for i in args.items if not _is_config(i)]
    if not configs:
        p.error("give a YAML config first, e.g. conf/interact_nav.yaml")
    try:
        faults.point("cli.start")
        _main(args, configs, overrides)
    except KeyboardInterrupt as err:  # outside a run (imports, config, env checks): nothing to keep
        signals.exit_interrupted("imap-train", signals.signum_of(err), "outside a training: no run was left half-done")
    finally:  # called in-process (tests, notebooks): the caller's signal handlers back
        signals.restore(saved)


def _main(args, configs: list[str], overrides: list[str]) -> None:
    from imap.rl.stops import TrainingInterrupted

    from imap.config import check_run_config

    try:
        for config in configs:
            check_run_config(config)
        if args.multirun:
            for sweep in multirun(configs, overrides, rollout=args.rollout, progress=not args.no_progress):
                print(f"sweep directory: {sweep}")
            return
        if len(configs) > 1:
            raise ConfigError(f"several configs ({', '.join(configs)}) make a sweep: add -m/--multirun")
        hydra = [o for o in overrides if o.lstrip("+~").startswith(("hydra.", "hydra/"))]
        if hydra:  # Hydra's own settings act in a sweep only; a single run would silently ignore them
            raise ConfigError(f"{hydra[0]}: hydra.* and hydra/ settings work in a sweep (-m/--multirun) only; a "
                              f"single run writes to run_dir= (its records: config.yaml, commands.jsonl)")
        run_one(configs[0], overrides, rollout=args.rollout, progress=not args.no_progress)
    except (TrainingInterrupted, *_fails()) as err:
        _exit(err, configs[0])


if __name__ == "__main__":
    main()
